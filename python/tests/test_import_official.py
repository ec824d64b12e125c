"""Tests of python/modi_py/import_official.py on official-format checkpoints written by official_ckpt.py.

Round trip (zip and legacy serialisation, run standalone from a temp dir like the Rust CLI does): the imported
file's forward (model_format.forward_gathered, float64 on the float32 file) equals the official dense reference
forward (float64) to <= 1e-5. Rejections: missing key, wrong shape, unsupported args, wrong topology, missing
foot, missing torch; the messages are checked and no output file is left behind.
"""

import copy
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import run_importer_standalone

torch = pytest.importorskip("torch")

from modi_py import hierarchy as H  # noqa: E402
from modi_py import import_official as IO  # noqa: E402
from modi_py import model_format as mf  # noqa: E402
from modi_py import official_ckpt as oc  # noqa: E402
from modi_py import reference as R  # noqa: E402

SMALL = [16, 8, 8, 8, 4]
SCRIPT = IO.__file__


@pytest.fixture(scope="module")
def official(tmp_path_factory):
    d = tmp_path_factory.mktemp("official")
    ckpt, g_ema = oc.make_official_checkpoint(channels=SMALL, seed=21)
    zip_p, legacy_p = str(d / "079999.pt"), str(d / "legacy.pt")
    oc.write_official_checkpoint(zip_p, ckpt=ckpt)
    oc.write_official_checkpoint(legacy_p, ckpt=ckpt, legacy=True)
    data = str(d / "edge_rot_data.npy")
    oc.write_edge_rot_data(data, mixamo_prefix=True, quaternion_objects=True)
    return {"dir": d, "ckpt": ckpt, "g_ema": g_ema, "zip": zip_p, "legacy": legacy_p, "data": data}


_run_standalone = run_importer_standalone


@pytest.mark.parametrize("which", ["zip", "legacy"])
def test_round_trip_matches_official_dense_forward(official, tmp_path, which):
    out = str(tmp_path / "model.safetensors")
    r = _run_standalone(tmp_path, "--ckpt", official[which], "--data", official["data"], "--out", out,
                        "--fps", "30", "--name", "jasper-test")
    assert r.returncode == 0, r.stderr
    tensors, meta = mf.read_model(out)
    assert mf.check_model(tensors, meta) == []
    assert meta["name"] == "jasper-test"
    assert meta["skeleton"]["joint_names"] == H.JASPER_NAMES  # mixamorig: stripped
    assert meta["skeleton"]["foot_joints"] == ["LeftFoot", "RightFoot"]
    assert np.allclose(meta["skeleton"]["offsets"], H.JASPER_OFFSETS_CM)
    assert meta["provenance"]["iterations"] == (79999 if which == "zip" else 0)
    mean = official["ckpt"]["mean_joints"][0, :, :, 0]
    assert np.array_equal(np.array(meta["normalisation"]["mean"]), mean)
    assert np.array_equal(np.array(meta["normalisation"]["std"]), official["ckpt"]["std_joints"][0, :, :, 0])
    # same tensors and metadata as the in-package converter
    t_ref, m_ref = R.official_to_modi(
        official["ckpt"]["g_ema"], joint_names=H.JASPER_NAMES, parents=H.JASPER_PARENTS,
        offsets=H.JASPER_OFFSETS_CM, offset_unit="cm", foot_joints=["LeftFoot", "RightFoot"], mean=mean,
        std=official["ckpt"]["std_joints"][0, :, :, 0], provenance=meta["provenance"], name="jasper-test")
    assert m_ref == meta
    assert set(t_ref) == set(tensors)
    assert max(np.abs(t_ref[k] - tensors[k]).max() for k in tensors) <= 1e-7
    # forward parity vs the official dense reference
    g = copy.deepcopy(official["g_ema"]).double()
    z = torch.randn(3, 512, dtype=torch.float64, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        ref, wp = g([z])
        ours, _ = mf.forward_gathered(tensors, meta, wp)
        w = mf.mapping(tensors, meta, z)
    err = (ours - ref).abs().max().item()
    print(f"\n{which}: imported-vs-official dense forward max abs err {err:.2e} "
          f"(|output| max {ref.abs().max().item():.1f}), w err {(w - wp[:, 0]).abs().max().item():.1e}")
    assert err <= 1e-5


def _write_variant(official, tmp_path, mutate):
    ck = dict(official["ckpt"])
    ck["g_ema"] = dict(ck["g_ema"])
    ck["args"] = copy.copy(ck["args"])
    mutate(ck)
    p = str(tmp_path / "variant.pt")
    torch.save(ck, p)
    return p


def _expect_error(official, tmp_path, capsys, ckpt, message, data=None, extra=()):
    out = str(tmp_path / "out.safetensors")
    rc = IO.main(["--ckpt", ckpt, "--data", data or official["data"], "--out", out, *extra])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert message in err, err
    assert not os.path.exists(out)
    assert [f for f in os.listdir(tmp_path) if f.startswith(".tmp-")] == []
    return err


def test_reject_missing_key(official, tmp_path, capsys):
    p = _write_variant(official, tmp_path, lambda ck: ck["g_ema"].pop("convs.4.conv.weight"))
    err = _expect_error(official, tmp_path, capsys, p,
                        "'convs.4.conv.weight' missing (expected shape (1, 8, 8, 10, 10, 3))")
    assert p in err


def test_reject_wrong_shape(official, tmp_path, capsys):
    def mut(ck):
        ck["g_ema"]["to_xyzs.1.conv.modulation.weight"] = torch.zeros(8, 256)
    p = _write_variant(official, tmp_path, mut)
    _expect_error(official, tmp_path, capsys, p,
                  "'to_xyzs.1.conv.modulation.weight' expected shape (8, 512), found (8, 256)")


def test_reject_unexpected_key_and_missing_g_ema(official, tmp_path, capsys):
    def mut(ck):
        ck["g_ema"]["noises.noise_0"] = torch.zeros(1)
    p = _write_variant(official, tmp_path, mut)
    _expect_error(official, tmp_path, capsys, p, "'noises.noise_0' unexpected")
    p = _write_variant(official, tmp_path, lambda ck: ck.pop("g_ema"))
    _expect_error(official, tmp_path, capsys, p, "key 'g_ema' is missing")


@pytest.mark.parametrize("field,value,message", [
    ("joints_pool", True, "args.joints_pool: expected False"),
    ("n_inplace_conv", 1, "args.n_inplace_conv: expected 2, found 1"),
    ("entity", "Joint", "args.entity: expected 'Edge', found 'Joint'"),
    ("glob_pos", False, "args.glob_pos: expected True, found False"),
    ("rotation_repr", "repr6d", "args.rotation_repr: expected 'quaternion', found 'repr6d'"),
])
def test_reject_unsupported_args(official, tmp_path, capsys, field, value, message):
    p = _write_variant(official, tmp_path, lambda ck: setattr(ck["args"], field, value))
    err = _expect_error(official, tmp_path, capsys, p, message)
    assert "unsupported training configuration" in err


def test_reject_mask_and_topology_mismatch(official, tmp_path, capsys):
    def mut(ck):
        m = ck["g_ema"]["convs.7.conv.mask"].clone()
        m[..., 0, 5, :] = 1
        ck["g_ema"]["convs.7.conv.mask"] = m
    p = _write_variant(official, tmp_path, mut)
    _expect_error(official, tmp_path, capsys, p, "convs.7.conv.mask does not match the pooling hierarchy")
    bandai = str(tmp_path / "bandai.npy")
    oc.write_edge_rot_data(bandai, names=H.BANDAI_NAMES, parents=H.BANDAI_PARENTS, offsets_cm=np.ones((19, 3)),
                           n_clips=1)
    err = _expect_error(official, tmp_path, capsys, official["zip"], "foot joints ['LeftFoot', 'RightFoot'] not found",
                        data=bandai)
    err = _expect_error(official, tmp_path, capsys, official["zip"],
                        "'convs.9.conv.weight' expected shape (1, 4, 8, 12, 22, 3), found (1, 4, 8, 12, 23, 3)",
                        data=bandai, extra=["--feet", "Foot_L,Foot_R"])
    assert "19 joints" in err


def test_reject_bad_files(official, tmp_path, capsys):
    _expect_error(official, tmp_path, capsys, str(tmp_path / "nope.pt"), "checkpoint file not found")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    _expect_error(official, tmp_path, capsys, str(junk), "cannot read as a PyTorch checkpoint")
    p = _write_variant(official, tmp_path, lambda ck: ck.__setitem__("mean_joints", np.zeros((1, 4, 23, 1))))
    _expect_error(official, tmp_path, capsys, p, "'mean_joints' expected shape (1, 23, 4, 1), found (1, 4, 23, 1)")


def test_missing_torch_message(official, tmp_path):
    fake = tmp_path / "fake"
    (fake / "torch").mkdir(parents=True)
    (fake / "torch" / "__init__.py").write_text("raise ImportError('no torch here')\n")
    out = str(tmp_path / "o.safetensors")
    r = _run_standalone(tmp_path, "--ckpt", official["zip"], "--data", official["data"], "--out", out,
                        env_extra={"PYTHONPATH": str(fake)})
    assert r.returncode == 2
    assert "pip install torch numpy" in r.stderr.splitlines()
    assert not os.path.exists(out)


def test_importer_hierarchy_copy_matches_package():
    for parents, feet in ((H.JASPER_PARENTS, H.JASPER_FEET), (H.BANDAI_PARENTS, H.BANDAI_FEET),
                          ([-1, 0, 1, 2, 3, 4], [5]), ([-1, 0, 0, 0], [])):
        assert IO.build_levels(parents, feet) == H.levels_to_json(H.build_hierarchy(parents, feet))


def test_importer_is_self_contained():
    src = open(SCRIPT).read()
    assert "modi_py" not in src.replace("modi_py/hierarchy.py", "")
    assert "safetensors" not in [line.split()[1] for line in src.splitlines() if line.startswith("import ")]


class _RunsCode:
    """Pickles as a call of `fn(*args)`: what a malicious checkpoint does to run code while it is loaded."""

    def __init__(self, fn, *args):
        self.fn, self.args = fn, args

    def __reduce__(self):
        return self.fn, self.args


@pytest.mark.parametrize("legacy", [False, True], ids=["zip", "legacy"])
def test_checkpoint_that_runs_code_is_refused(official, tmp_path, legacy):
    """A checkpoint whose pickle calls os.system (or builtins.exec) is refused by name; the call never happens."""
    marker = tmp_path / "pwned"
    for fn, arg, shown in ((os.system, f"touch {marker}", f"'{os.system.__module__}.system'"),
                           (exec, f"open({str(marker)!r}, 'w').close()", "'__builtin__.exec'")):  # protocol 2 name
        ck = dict(official["ckpt"])
        ck["args"] = _RunsCode(fn, arg)
        p = str(tmp_path / f"evil_{legacy}.pt")
        torch.save(ck, p, _use_new_zipfile_serialization=not legacy)
        out = str(tmp_path / "evil.safetensors")
        r = _run_standalone(tmp_path, "--ckpt", p, "--data", official["data"], "--out", out)
        assert r.returncode == 2, r.stderr
        assert f"refusing to load global {shown}" in r.stderr and p in r.stderr, r.stderr
        assert not marker.exists() and not os.path.exists(out)


def test_data_file_that_runs_code_is_refused(official, tmp_path):
    """An edge_rot_data.npy object array whose pickle calls os.system is refused by name; nothing runs."""
    marker = tmp_path / "pwned"
    arr = np.empty(1, dtype=object)
    arr[0] = {"rot_edge_no_root": _RunsCode(os.system, f"touch {marker}")}
    p = str(tmp_path / "evil.npy")
    np.save(p, arr, allow_pickle=True)
    out = str(tmp_path / "evil.safetensors")
    r = _run_standalone(tmp_path, "--ckpt", official["zip"], "--data", p, "--out", out)
    assert r.returncode == 2, r.stderr
    assert f"refusing to load global '{os.system.__module__}.system'" in r.stderr and p in r.stderr, r.stderr
    assert not marker.exists() and not os.path.exists(out)
