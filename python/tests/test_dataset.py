"""Tests of the BVH reader and the Bandai dataset builder (numpy only).

Oracles: hand-computed rotations/positions, the BVH file's own FK (an independent code path: per-joint position
channels and Euler channels, vs our edge-rotation representation + edge-FK), exact clip arithmetic, numpy statistics.
Real Bandai files are used only when MODI_DATA_DIR is set (it must contain bandai/heldout.txt and either the tarball
or extracted BVHs; MODI_BVH_DIR may point at an already extracted tree).
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

from modi_py import dataset as ds
from modi_py.bvh import BvhError, axis_rotation, mat_to_quat, quat_to_mat, read_bvh, world_transforms
from modi_py.hierarchy import BANDAI_NAMES, BANDAI_PARENTS

# Bandai hierarchy with joint_Root and the toes, in file order: (name, parent name, offset cm)
BANDAI_FILE = [
    ("joint_Root", None, (0, 0, 0)), ("Hips", "joint_Root", (4.6, 91.5, -3.0)), ("Spine", "Hips", (15.7357, 0, 0)),
    ("Chest", "Spine", (8.98455, -0.406207, 0)), ("Neck", "Chest", (16.3773, 0, 0)), ("Head", "Neck", (6.45672, 0, 0)),
    ("Shoulder_L", "Chest", (12.9942, -0.242716, 4.98039)), ("UpperArm_L", "Shoulder_L", (5.34809, 0, 0)),
    ("LowerArm_L", "UpperArm_L", (24.3286, 0, 0)), ("Hand_L", "LowerArm_L", (22.2916, 0, 0)),
    ("Shoulder_R", "Chest", (12.9945, -0.242716, -4.98039)), ("UpperArm_R", "Shoulder_R", (-5.34813, 0, 0)),
    ("LowerArm_R", "UpperArm_R", (-24.3289, 0.0003, 0)), ("Hand_R", "LowerArm_R", (-22.2915, 0, 0)),
    ("UpperLeg_L", "Hips", (-2.19248, -6.46944, 0)), ("LowerLeg_L", "UpperLeg_L", (39.0811, 0, 0)),
    ("Foot_L", "LowerLeg_L", (40.9854, 0, 0)), ("Toes_L", "Foot_L", (11.7543, 0, 0)),
    ("UpperLeg_R", "Hips", (-2.19251, 6.46944, 0)), ("LowerLeg_R", "UpperLeg_R", (-39.0811, 0, -0.04)),
    ("Foot_R", "LowerLeg_R", (-40.9854, 0, 0)), ("Toes_R", "Foot_R", (-11.7543, 0, 0)),
]
CH6 = "Xposition Yposition Zposition Zrotation Xrotation Yrotation"


def write_bvh(path: Path, joints=BANDAI_FILE, n_frames: int = 80, seed: int = 0, drop: str | None = None,
              nan_at: tuple | None = None, root_motion: bool = True) -> Path:
    """Write a Bandai-like BVH: 6 channels per joint (ZXY), smooth random rotations, position channels = OFFSET
    (Hips: a walking trajectory), joint_Root with its own translation / yaw. Returns the path."""
    rng = np.random.default_rng(seed)
    if drop is not None:
        joints = [j for j in joints if j[0] != drop and j[1] != drop]
    children: dict = {}
    for n, p, _ in joints:
        children.setdefault(p, []).append(n)
    off = {n: o for n, _, o in joints}
    lines = ["HIERARCHY"]

    def emit(name, depth, root):
        ind = "\t" * depth
        lines.append(f"{ind}{'ROOT' if root else 'JOINT'} {name}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}\tOFFSET {off[name][0]} {off[name][1]} {off[name][2]}")
        lines.append(f"{ind}\tCHANNELS 6 {CH6}")
        kids = children.get(name, [])
        for c in kids:
            emit(c, depth + 1, False)
        if not kids:
            lines.extend([f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET 0.0 0.0 0.0", f"{ind}\t}}"])
        lines.append(f"{ind}}}")

    emit(joints[0][0], 0, True)
    t = np.arange(n_frames)
    rows = []
    phase = rng.uniform(0, 2 * np.pi, (len(joints), 3))
    amp = rng.uniform(5, 40, (len(joints), 3))
    for k in range(n_frames):
        vals = []
        for j, (n, p, o) in enumerate(joints):
            pos = list(o)
            if n == "Hips" and root_motion:
                pos = [o[0] + 3.0 * k, o[1] + 2 * math.sin(0.3 * k), o[2] + 1.5 * k]
            if n == "joint_Root":
                pos = [10.0, 0.0, -5.0]
            rot = amp[j] * np.sin(0.1 * t[k] + phase[j])  # degrees, Z X Y
            if n == "joint_Root":
                rot = np.array([0.0, 0.0, 30.0])
            vals += pos + list(rot)
        if nan_at is not None and k == nan_at[0]:
            vals[nan_at[1]] = float("nan")
        rows.append(" ".join(f"{v:.6f}" for v in vals))
    lines += ["MOTION", f"Frames:\t{n_frames}", "Frame Time:\t0.0333333"] + rows
    path.write_text("\n".join(lines) + "\n")
    return path


def test_axis_rotation_hand_values():
    """Rz(90) maps x to y, Rx(90) maps y to z, Ry(90) maps z to x (right-handed), exact to 1e-15."""
    a = np.deg2rad(90.0)
    assert np.allclose(axis_rotation("Z", np.array(a)) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    assert np.allclose(axis_rotation("X", np.array(a)) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    assert np.allclose(axis_rotation("Y", np.array(a)) @ [0, 0, 1], [1, 0, 0], atol=1e-15)


def test_quaternion_roundtrip_and_hand_value():
    """mat->quat->mat is the identity map (err < 1e-12); 90 deg about Y is (cos45, 0, sin45, 0)."""
    q = mat_to_quat(axis_rotation("Y", np.array(np.pi / 2)))
    assert np.allclose(q, [math.sqrt(.5), 0, math.sqrt(.5), 0], atol=1e-12)
    rng = np.random.default_rng(1)
    R = axis_rotation("Z", rng.uniform(-3, 3, 50)) @ axis_rotation("X", rng.uniform(-3, 3, 50)) @ \
        axis_rotation("Y", rng.uniform(-3, 3, 50))
    err = np.abs(quat_to_mat(mat_to_quat(R)) - R).max()
    assert err < 1e-12, err


def test_zxy_channel_order_hand_computed(tmp_path):
    """A 2-joint file: root rotated Z=90 then X=90 (channel order Z X Y); child offset (1,0,0) must land at
    R_z(90) R_x(90) (1,0,0) = (0,1,0) from the root; with order X Z it would be (0,0,1)."""
    p = tmp_path / "two.bvh"
    p.write_text("HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation "
                 "Xrotation Yrotation\n JOINT B\n {\n  OFFSET 1 0 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n"
                 "  End Site\n  {\n   OFFSET 0 0 0\n  }\n }\n}\nMOTION\nFrames: 1\nFrame Time: 0.033333\n"
                 "5 6 7 90 90 0 0 0 0\n")
    b = read_bvh(p)
    _, pw = world_transforms(b)
    assert np.allclose(pw[0, 0], [5, 6, 7])
    assert np.allclose(pw[0, 1], [5, 7, 7], atol=1e-12), pw[0, 1]
    p2 = tmp_path / "two_xz.bvh"
    p2.write_text(p.read_text().replace("Zrotation Xrotation Yrotation\n JOINT", "Xrotation Zrotation Yrotation\n JOINT"))
    _, pw2 = world_transforms(read_bvh(p2))
    assert np.allclose(pw2[0, 1], [5, 6, 8], atol=1e-12), pw2[0, 1]


def test_edge_fk_matches_bvh_fk_synthetic(tmp_path):
    """Our edge representation + edge-FK reproduces the file's own FK for all 19 joints (tolerance 1e-6 cm; the
    synthetic file has position channels == OFFSETs). joint_Root's translation and 30 deg yaw are composed into
    the root."""
    f = write_bvh(tmp_path / "a.bvh", n_frames=70)
    fm = ds.convert_bvh(read_bvh(f))
    p = ds.edge_fk(fm.quats, fm.root_pos, fm.offsets, BANDAI_PARENTS)
    err = np.abs(p - fm.world_pos).max()
    assert err < 1e-6, err
    # the root includes joint_Root: Hips world position = (10,0,-5) + Ry(30) @ hips_pos
    hips = np.array([4.6, 91.5, -3.0])
    expect = np.array([10.0, 0.0, -5.0]) + axis_rotation("Y", np.array(np.deg2rad(30))) @ hips
    assert np.allclose(fm.root_pos[0], expect, atol=1e-5)
    # edges directly under the root are identity; quaternions are unit and sign-continuous
    for name in ("Spine", "UpperLeg_L", "UpperLeg_R"):
        assert np.allclose(fm.quats[:, BANDAI_NAMES.index(name)], [1, 0, 0, 0])
    assert np.allclose(np.linalg.norm(fm.quats, axis=-1), 1, atol=1e-12)
    assert (np.sum(fm.quats[1:] * fm.quats[:-1], -1) >= 0).all()


def test_clip_tensor_velocity_and_contacts(tmp_path):
    """Clip layout: (4, 22, 64); v[0] = 0 and cumsum(v) = p - p[start]; contacts are 0/1 in channel 0 only."""
    fm = ds.convert_bvh(read_bvh(write_bvh(tmp_path / "a.bvh", n_frames=100)))
    assert ds.clip_starts(100) == [0, 32]
    assert ds.clip_starts(63) == [] and ds.clip_starts(64) == [0] and ds.clip_starts(128) == [0, 32, 64]
    x = ds.clip_tensor(fm, 32)
    assert x.shape == (4, 22, 64)
    v = x[:3, 19]
    assert np.all(v[:, 0] == 0)
    assert np.allclose(np.cumsum(v, -1).T, fm.root_pos[32:96] - fm.root_pos[32], atol=1e-9)
    assert set(np.unique(x[0, 20:])) <= {0.0, 1.0} and np.all(x[1:, 20:] == 0) and np.all(x[3, 19] == 0)
    assert np.allclose(x[:, :19].transpose(2, 1, 0), fm.quats[32:96])


def test_velocity_contact_heuristic_hand_case():
    """Foot still for frames 0..4, then moving 3 cm/frame: threshold 0.05*40 = 2 cm over 2 frames."""
    pos = np.zeros((10, 1, 3))
    pos[5:, 0, 0] = 3.0 * np.arange(1, 6)
    c = ds.velocity_contacts(pos, np.array([40.0]))[:, 0]
    # |p[t+1]-p[t-1]|: t=1..3 -> 0; t=4 -> 3; t=5.. -> >= 3 ; first/last frames forced to 1
    assert c.tolist() == [1, 1, 1, 1, 0, 0, 0, 0, 0, 1]


def test_normalisation_tables():
    """mean/std per (entity, channel) over clips x frames, population std, clipped >= 1e-9, contacts 0/1."""
    rng = np.random.default_rng(0)
    raw = rng.normal(size=(5, 4, 22, 64))
    raw[:, :, 1] = [[1], [0], [0], [0]]  # constant identity entity
    mean, std = ds.normalisation(raw)
    assert mean.shape == (22, 4)
    assert np.allclose(mean[3, 2], raw[:, 2, 3].mean()) and np.allclose(std[3, 2], raw[:, 2, 3].std(ddof=0))
    assert np.all(std[1] == 1e-9) and np.allclose(mean[1], [1, 0, 0, 0])
    assert np.all(mean[-2:] == 0) and np.all(std[-2:] == 1)
    x = ds.normalise(raw, mean, std)
    assert np.allclose(ds.denormalise(x.astype(np.float64), mean, std)[:, :, :20], raw[:, :, :20], atol=1e-5)
    assert np.array_equal(x[:, :, 20:], raw[:, :, 20:].astype(np.float32))


def test_errors_name_the_file(tmp_path):
    """Missing joint, too short, NaN value and a truncated MOTION all raise BvhError naming the file."""
    f = write_bvh(tmp_path / "nohead.bvh", drop="Head")
    with pytest.raises(BvhError, match=r"nohead\.bvh.*missing joints \['Head'\]"):
        ds.convert_bvh(read_bvh(f))
    f = write_bvh(tmp_path / "short.bvh", n_frames=30)
    with pytest.raises(BvhError, match=r"short\.bvh: too short: 30 frames"):
        ds.convert_bvh(read_bvh(f))
    f = write_bvh(tmp_path / "nan.bvh", nan_at=(3, 7))
    with pytest.raises(BvhError, match=r"nan\.bvh: non-finite value at frame 3, channel 7"):
        read_bvh(f)
    f = tmp_path / "trunc.bvh"
    f.write_text("\n".join(write_bvh(tmp_path / "x.bvh").read_text().splitlines()[:-1]) + "\n")
    with pytest.raises(BvhError, match=r"trunc\.bvh: MOTION has"):
        read_bvh(f)


def test_build_excludes_heldout_and_skips(tmp_path):
    """build(): held-out files never enter training or the statistics; unmappable files are skipped (listed) or,
    with on_error='stop', raise."""
    data = tmp_path / "data"
    bvh = data / "bvh"
    bvh.mkdir(parents=True)
    (data / "bandai").mkdir()
    for k in range(3):
        write_bvh(bvh / f"clip_{k}.bvh", n_frames=96, seed=k)
    write_bvh(bvh / "broken.bvh", drop="Neck")
    (data / "bandai" / "heldout.txt").write_text("clip_1.bvh\n")
    out = ds.build(data, tmp_path / "cache", bvh_dir=bvh, verbose=False)
    d = ds.load(out)
    assert set(d["train_files"]) == {"clip_0.bvh", "clip_2.bvh"} and set(d["heldout_files"]) == {"clip_1.bvh"}
    assert d["train"].shape == (4, 4, 22, 64) and d["heldout"].shape == (2, 4, 22, 64)
    assert d["stats"]["skipped"] == 1 and "broken.bvh" in d["stats"]["skipped_reasons"][0]
    # statistics come from the training clips only
    raw = np.stack([ds.clip_tensor(ds.convert_bvh(read_bvh(bvh / f"clip_{k}.bvh")), s) for k in (0, 2)
                    for s in (0, 32)])
    mean, std = ds.normalisation(raw)
    assert np.allclose(d["mean"][:19], mean[:19], atol=1e-12) and np.allclose(d["std"], std, atol=1e-12)
    assert d["names"] == BANDAI_NAMES and d["parents"] == BANDAI_PARENTS
    with pytest.raises(BvhError, match="broken.bvh"):
        ds.build(data, tmp_path / "cache2", on_error="stop", bvh_dir=bvh, verbose=False)


def _real_bvh_dir() -> Path | None:
    d = os.environ.get("MODI_DATA_DIR")
    if not d:
        return None
    if os.environ.get("MODI_BVH_DIR"):
        return Path(os.environ["MODI_BVH_DIR"])
    fx = Path(d) / "fixtures"
    return fx if fx.is_dir() else None


@pytest.mark.skipif(_real_bvh_dir() is None, reason="MODI_DATA_DIR not set (real Bandai files)")
def test_edge_fk_matches_bvh_fk_real_files():
    """On real Bandai BVHs, edge-FK with HIERARCHY OFFSETs reproduces the file's own FK (which uses the per-frame
    position channels) within 1e-3 cm (measured: ~1.6e-5 cm, from position channels differing from the OFFSETs by
    <= 9e-6 cm)."""
    root = _real_bvh_dir()
    files = sorted(root.rglob("*bandai*.bvh"))[:4] or sorted(root.rglob("*.bvh"))[:4]
    files = [f for f in files if "bandai" in f.name.lower() or "dataset-" in f.name]
    assert files, f"no Bandai BVH under {root}"
    for f in files:
        fm = ds.convert_bvh(read_bvh(f), min_frames=1)
        p = ds.edge_fk(fm.quats, fm.root_pos, fm.offsets, BANDAI_PARENTS)
        err = np.abs(p - fm.world_pos).max()
        assert err < 1e-3, (f, err)
        assert fm.pos_channel_dev < 1e-4, (f, fm.pos_channel_dev)


def test_comments_and_crlf_are_ignored(tmp_path):
    """`#` and `//` comments (the official layout's `End Site #name: X`) and CRLF line ends parse to exactly the same
    joints, offsets and motion as the plain file."""
    plain = ("HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation "
             "Yrotation\n JOINT B\n {\n  OFFSET 1 2 3\n  CHANNELS 3 Zrotation Xrotation Yrotation\n  End Site\n  {\n"
             "   OFFSET 0 0 4\n  }\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.033333\n1 2 3 10 20 30 4 5 6\n"
             "0 0 0 0 0 0 0 0 0\n")
    noisy = (plain.replace("  End Site\n", "  End Site #name: B_tip\n")
             .replace(" JOINT B\n", " JOINT B // the child\n").replace("MOTION\n", "# motion follows\nMOTION\n")
             .replace("\n", "\r\n"))
    (tmp_path / "plain.bvh").write_text(plain)
    (tmp_path / "noisy.bvh").write_bytes(noisy.encode())
    a, b = read_bvh(tmp_path / "plain.bvh"), read_bvh(tmp_path / "noisy.bvh")
    assert a.names == b.names == ["A", "B"]
    assert np.array_equal(a.offsets, b.offsets) and np.array_equal(a.motion, b.motion)


@pytest.mark.skipif(not os.environ.get("MODI_DATA_DIR"), reason="MODI_DATA_DIR not set (official-layout fixture)")
def test_official_layout_fixture_parses():
    """The official MoDi BVH layout (End Site #name: comments) reads with one joint per ROOT/JOINT line."""
    f = Path(os.environ["MODI_DATA_DIR"]) / "fixtures" / "modi_generated_mixamo_30441.bvh"
    b = read_bvh(f)
    text = f.read_text()
    n = sum(1 for ln in text.splitlines() if ln.strip().split()[:1] in (["ROOT"], ["JOINT"]))
    assert len(b.names) == n and b.motion.shape[1] == sum(len(c) for c in b.channels)
