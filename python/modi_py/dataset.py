"""Bandai Namco motion dataset -> MoDi edge-rotation clips (numpy only).

Representation (spec §1.1/§1.2, §2.1), per clip, tensor (4 channels, J = 22 entities, 64 frames):
- entities 0..18: the 19 joints of `hierarchy.BANDAI_NAMES` (Hips root, Toes dropped). Entity 0 is the root world
  rotation (the Hips world rotation, which already includes `joint_Root`'s transform). Entity i > 0 is the edge
  (parent(i) -> i) and stores the LOCAL rotation of its parent joint; edges directly under the root (Spine, UpperLeg_L,
  UpperLeg_R) store identity. Quaternions (w, x, y, z), sign-continuous over time inside a file, and each file's
  per-joint sequence is flipped as a whole into the hemisphere of the first file's mean (`hemisphere_align`).
- entity 19: root (Hips) world position in cm, first frame of the clip subtracted, as a velocity
  v[0] = 0, v[t] = p[t] - p[t-1] (cm / frame, world axes, Y up), padded with a 0 4th channel.
- entities 20, 21: foot contact of Foot_L, Foot_R in channel 0 (channels 1..3 = 0), the official velocity heuristic
  (spec §2.1): contact = 1 unless the foot moved >= 0.05 x |foot OFFSET| (0.05 x 40.99 cm = 2.05 cm) between
  frames t-1 and t+1; first and last frame of a file are 1. Computed on the whole file, then cut.
- Clips: 64 frames, stride 32, cut from each file (files shorter than 64 frames are skipped, reported).
- Normalisation: mean/std per (entity, channel) over all training clips x frames, population std clipped >= 1e-9;
  contacts are appended un-normalised (mean 0, std 1). Tables are (J, 4) entity-major.
- Skeleton: names, parents, OFFSETs (cm) of the 19 joints from the HIERARCHY (identical in every Bandai file). The
  per-frame position channels of the non-root joints equal the OFFSETs to <= 1e-5 cm in every file checked (the build
  records the maximum deviation in the cache's `stats`); edge-FK therefore uses the OFFSETs.

Held-out clips (`heldout.txt`, file names) are never part of the training tensor or the statistics; they are written
separately (normalised with the training statistics) for evaluation.

CLI: `python3 -m modi_py.dataset --data-dir DIR [--out runs/data] [--on-error skip|stop]`. DIR (or MODI_DATA_DIR) is
either a folder holding `bandai/bandai_dataset.tar.xz` (extracted once into `<out>/extracted/`), or a folder that
already contains the extracted BVH files anywhere below it.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tarfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .bvh import Bvh, BvhError, mat_to_quat, quat_to_mat, read_bvh, world_transforms

CLIP_LEN = 64
STRIDE = 32
FPS = 30.0
FOOT_NAMES = ("Foot_L", "Foot_R")
CONTACT_FACTOR = 0.05  # official heuristic: threshold = 0.05 x |foot offset| over 2 frames
CACHE_VERSION = 1


def bandai_skeleton() -> tuple[list[str], list[int]]:
    """The project's 19-joint Bandai skeleton (names, parents), owned by `modi_py.hierarchy`."""
    from .hierarchy import BANDAI_NAMES, BANDAI_PARENTS
    return list(BANDAI_NAMES), list(BANDAI_PARENTS)


@dataclass
class FileMotion:
    """One BVH file converted to the edge representation (before clipping). Shapes use T = frames of the file.

    quats: (T, 19, 4) float64 (w,x,y,z); root_pos: (T, 3) cm; contacts: (T, 2) in {0,1};
    offsets: (19, 3) cm; world_pos: (T, 19, 3) cm, the file's own FK positions (for checks).
    """

    name: str
    quats: np.ndarray
    root_pos: np.ndarray
    contacts: np.ndarray
    offsets: np.ndarray
    world_pos: np.ndarray
    pos_channel_dev: float


def quat_continuity(q: np.ndarray) -> np.ndarray:
    """(T, ..., 4) -> same with signs flipped so that consecutive frames have a non-negative dot product."""
    q = q.copy()
    for t in range(1, q.shape[0]):
        d = np.sum(q[t] * q[t - 1], axis=-1, keepdims=True)
        q[t] = np.where(d < 0, -q[t], q[t])
    return q


def hemisphere_align(q: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Flip whole per-joint sequences q (T, J, 4) so that their mean lies in the hemisphere of ref (J, 4).

    Continuity inside a file is kept; across files it removes the arbitrary +-q choice for rotations near 180 deg
    (the Bandai hip joints: bones along local +X), which would otherwise make the data bimodal."""
    s = np.sign(np.sum(q.mean(0) * ref, axis=-1))
    s[s == 0] = 1
    return q * s[None, :, None]


def edge_fk(quats: np.ndarray, root_pos: np.ndarray, offsets: np.ndarray, parents: list[int]) -> np.ndarray:
    """Edge forward kinematics (spec §2.3). quats (..., J, 4) (normalised here), root_pos (..., 3),
    offsets (J, 3) -> joint positions (..., J, 3), same units as offsets/root_pos."""
    R = quat_to_mat(quats)
    Rw = [None] * len(parents)
    pw = [None] * len(parents)
    for i, p in enumerate(parents):
        if p < 0:
            Rw[i], pw[i] = R[..., i, :, :], root_pos
        else:
            Rw[i] = Rw[p] @ R[..., i, :, :]
            pw[i] = pw[p] + np.einsum("...ab,b->...a", Rw[i], offsets[i])
    return np.stack(pw, -2)


def velocity_contacts(foot_pos: np.ndarray, foot_offset_len: np.ndarray) -> np.ndarray:
    """Official velocity heuristic. foot_pos (T, F, 3) cm, foot_offset_len (F,) cm -> (T, F) float {0,1}."""
    T = foot_pos.shape[0]
    c = np.ones(foot_pos.shape[:2])
    if T > 2:
        d = np.linalg.norm(foot_pos[2:] - foot_pos[:-2], axis=-1)
        c[1:-1] = (d < CONTACT_FACTOR * foot_offset_len[None]).astype(np.float64)
    return c


def convert_bvh(b: Bvh, min_frames: int = CLIP_LEN) -> FileMotion:
    """Map a parsed Bandai BVH to the 19-joint edge representation; raises BvhError naming the file."""
    names, parents = bandai_skeleton()
    missing = [n for n in names if n not in b.names]
    if missing:
        raise BvhError(f"{b.path}: cannot map to the Bandai skeleton: missing joints {missing}")
    idx = [b.names.index(n) for n in names]
    for i, (n, p) in enumerate(zip(names, parents)):
        if p >= 0:
            # the kept parent must be the joint's BVH parent (nothing is dropped between kept joints)
            if b.parents[idx[i]] != idx[p]:
                got = b.names[b.parents[idx[i]]] if b.parents[idx[i]] >= 0 else "<none>"
                raise BvhError(f"{b.path}: joint '{n}' has parent '{got}', expected '{names[p]}'")
    if b.n_frames < min_frames:
        raise BvhError(f"{b.path}: too short: {b.n_frames} frames, need >= {min_frames}")
    Rw, pw = world_transforms(b)
    Rw, pw = Rw[:, idx], pw[:, idx]
    T, J = Rw.shape[:2]
    local = np.empty_like(Rw)
    local[:, 0] = Rw[:, 0]
    for i, p in enumerate(parents):
        if p < 0:
            continue
        pp = parents[p]
        if pp < 0:
            local[:, i] = np.eye(3)  # edge directly under the root: identity
        else:
            local[:, i] = np.swapaxes(Rw[:, pp], -1, -2) @ Rw[:, p]  # local rotation of the parent joint
    q = quat_continuity(mat_to_quat(local))
    offsets = b.offsets[idx].copy()
    offsets[0] = 0.0
    tl = b.local_translations()[:, idx]
    dev = float(np.abs(tl[:, 1:] - offsets[None, 1:]).max())
    feet = [names.index(f) for f in FOOT_NAMES]
    contacts = velocity_contacts(pw[:, feet], np.linalg.norm(offsets[feet], axis=-1))
    if not (np.isfinite(q).all() and np.isfinite(pw).all()):
        raise BvhError(f"{b.path}: non-finite rotation or position after conversion")
    return FileMotion(Path(b.path).name, q, pw[:, 0].copy(), contacts, offsets, pw, dev)


def clip_tensor(fm: FileMotion, start: int, length: int = CLIP_LEN) -> np.ndarray:
    """Cut one raw (un-normalised) clip: (4, 22, length) float64; contacts in entities 20, 21 channel 0."""
    sl = slice(start, start + length)
    J = fm.quats.shape[1]
    x = np.zeros((length, J + 3, 4))
    x[:, :J] = fm.quats[sl]
    p = fm.root_pos[sl] - fm.root_pos[start]
    v = np.zeros_like(p)
    v[1:] = p[1:] - p[:-1]
    x[:, J, :3] = v
    x[:, J + 1, 0] = fm.contacts[sl, 0]
    x[:, J + 2, 0] = fm.contacts[sl, 1]
    return np.transpose(x, (2, 1, 0))


def clip_starts(n_frames: int, length: int = CLIP_LEN, stride: int = STRIDE) -> list[int]:
    """Start frames of the windows of `length` with `stride` that fit into n_frames."""
    return list(range(0, n_frames - length + 1, stride))


def find_bvh_root(data_dir: Path, cache_dir: Path) -> Path:
    """Folder to search for BVHs: an extracted tree under data_dir, or the tarball extracted into cache_dir."""
    tar = data_dir / "bandai" / "bandai_dataset.tar.xz"
    if tar.is_file():
        dest = cache_dir / "extracted"
        marker = dest / ".complete"
        if not marker.exists():
            print(f"extracting {tar} -> {dest}", file=sys.stderr)
            tmp = cache_dir / f"extracted.tmp{os.getpid()}"
            tmp.mkdir(parents=True, exist_ok=True)
            with tarfile.open(tar) as tf:
                tf.extractall(tmp, filter="data")
            if dest.exists():
                import shutil
                shutil.rmtree(dest)
            tmp.rename(dest)
            marker.write_text("ok\n")
        return dest
    if any(data_dir.rglob("*.bvh")):
        return data_dir
    raise FileNotFoundError(f"{data_dir}: no bandai/bandai_dataset.tar.xz and no .bvh files below it")


def read_heldout(data_dir: Path) -> set[str]:
    """Held-out file names from `<data_dir>/bandai/heldout.txt` (or `<data_dir>/heldout.txt`)."""
    for p in (data_dir / "bandai" / "heldout.txt", data_dir / "heldout.txt"):
        if p.is_file():
            return {ln.strip() for ln in p.read_text().splitlines() if ln.strip()}
    raise FileNotFoundError(f"{data_dir}: heldout.txt not found (looked in bandai/heldout.txt and heldout.txt)")


def normalisation(raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """raw (N, 4, J, T) -> mean, std (J, 4) entity-major; contacts (last 2 entities) get mean 0, std 1."""
    mean = raw.mean(axis=(0, 3)).T.copy()
    std = np.maximum(raw.std(axis=(0, 3)).T, 1e-9)
    mean[-2:], std[-2:] = 0.0, 1.0
    return mean, std


def normalise(raw: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """(N, 4, J, T) raw -> normalised float32 with the (J, 4) tables (contacts pass through: mean 0, std 1)."""
    return ((raw - mean.T[None, :, :, None]) / std.T[None, :, :, None]).astype(np.float32)


def denormalise(x: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """(N, 4, J, T) normalised -> raw (same dtype as x promoted with the tables)."""
    return x * std.T[None, :, :, None] + mean.T[None, :, :, None]


def build(data_dir: Path, out_dir: Path, on_error: str = "skip", limit: int | None = None,
          verbose: bool = True, bvh_dir: Path | None = None) -> Path:
    """Build the cache `<out_dir>/bandai_clips.npz` (atomically) and return its path.

    Arrays: train (N,4,22,64) f32 normalised; heldout (M,4,22,64) f32 normalised with the training tables;
    mean, std (22,4) f64; offsets (19,3) cm; parents (19,) int; names; train_files/heldout_files (per clip source
    file names); train_starts/heldout_starts; fps; stats (JSON string)."""
    data_dir, out_dir = Path(data_dir), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    root = Path(bvh_dir) if bvh_dir else find_bvh_root(data_dir, out_dir)
    held = read_heldout(data_dir)
    files = sorted(root.rglob("*.bvh"), key=lambda p: p.name)
    if limit:
        files = files[:limit]
    names, parents = bandai_skeleton()
    clips = {"train": [], "heldout": []}
    src = {"train": [], "heldout": []}
    starts = {"train": [], "heldout": []}
    skipped: list[str] = []
    offsets = None
    ref_q = None
    max_dev = 0.0
    t0 = time.time()
    for k, f in enumerate(files):
        try:
            fm = convert_bvh(read_bvh(f))
        except BvhError as e:
            if on_error == "stop":
                raise
            skipped.append(str(e))
            continue
        if offsets is None:
            offsets = fm.offsets
        elif np.abs(fm.offsets - offsets).max() > 1e-6:
            msg = f"{f}: skeleton OFFSETs differ from the first file's by {np.abs(fm.offsets - offsets).max():.3g} cm"
            if on_error == "stop":
                raise BvhError(msg)
            skipped.append(msg)
            continue
        max_dev = max(max_dev, fm.pos_channel_dev)
        if ref_q is None:
            ref_q = fm.quats.mean(0)
            ref_q /= np.linalg.norm(ref_q, axis=-1, keepdims=True)
        fm.quats = hemisphere_align(fm.quats, ref_q)
        split = "heldout" if f.name in held else "train"
        for s in clip_starts(fm.quats.shape[0]):
            clips[split].append(clip_tensor(fm, s))
            src[split].append(f.name)
            starts[split].append(s)
        if verbose and (k + 1) % 500 == 0:
            print(f"  {k + 1}/{len(files)} files, {len(clips['train'])} train clips, {time.time() - t0:.0f}s",
                  file=sys.stderr)
    if not clips["train"]:
        raise RuntimeError(f"{root}: no usable training clips ({len(skipped)} files skipped)")
    raw_tr = np.stack(clips["train"])
    mean, std = normalisation(raw_tr)
    tr = normalise(raw_tr, mean, std)
    raw_ho = np.stack(clips["heldout"]) if clips["heldout"] else np.zeros((0,) + raw_tr.shape[1:])
    ho = normalise(raw_ho, mean, std)
    stats = {"files": len(files), "skipped": len(skipped), "skipped_reasons": skipped[:50],
             "train_clips": int(tr.shape[0]), "heldout_clips": int(ho.shape[0]),
             "heldout_files_listed": len(held), "heldout_files_found": len(set(src["heldout"])),
             "max_position_channel_minus_offset_cm": max_dev, "version": CACHE_VERSION,
             "contact_fraction_train": float(raw_tr[:, 0, -2:].mean())}
    out = out_dir / "bandai_clips.npz"
    with atomic_path(out) as tmp:  # the temporary name ends in .npz, so np.savez keeps it as given
        np.savez(tmp, train=tr, heldout=ho, mean=mean, std=std, offsets=offsets, parents=np.array(parents),
                 names=np.array(names), train_files=np.array(src["train"]), heldout_files=np.array(src["heldout"]),
                 train_starts=np.array(starts["train"]), heldout_starts=np.array(starts["heldout"]),
                 fps=np.array(FPS), stats=np.array(json.dumps(stats)))
    if verbose:
        print(json.dumps({k: v for k, v in stats.items() if k != "skipped_reasons"}), file=sys.stderr)
    return out


def load(path: Path) -> dict:
    """Load a cache written by `build` into a dict of numpy arrays (stats parsed from JSON)."""
    path = Path(path)
    if path.is_dir():
        path = path / "bandai_clips.npz"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: dataset cache not found; build it with python3 -m modi_py.dataset")
    with np.load(path) as z:
        d = {k: z[k] for k in z.files}
    d["stats"] = json.loads(str(d["stats"]))
    d["names"] = [str(n) for n in d["names"]]
    d["parents"] = [int(p) for p in d["parents"]]
    return d


def resolve_data_dir(arg: str | None) -> Path:
    """--data-dir, else $MODI_DATA_DIR; error if neither is given."""
    d = arg or os.environ.get("MODI_DATA_DIR")
    if not d:
        raise SystemExit("no data directory: pass --data-dir or set MODI_DATA_DIR")
    p = Path(d)
    if not p.is_dir():
        raise SystemExit(f"data directory {p} does not exist")
    return p


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data-dir", help="folder with bandai/bandai_dataset.tar.xz (default $MODI_DATA_DIR)")
    ap.add_argument("--out", default="runs/data", help="cache folder (default runs/data)")
    ap.add_argument("--on-error", choices=["skip", "stop"], default="skip",
                    help="unmappable BVH: skip it (listed in stats) or stop with its error")
    ap.add_argument("--bvh-dir", default=None,
                    help="already-extracted BVH tree to use instead of extracting the tarball (heldout.txt is "
                         "still read from --data-dir)")
    ap.add_argument("--limit", type=int, default=None, help="use only the first N files (debugging)")
    a = ap.parse_args(argv)
    out = build(resolve_data_dir(a.data_dir), Path(a.out), a.on_error, a.limit, bvh_dir=a.bvh_dir)
    print(out)


if __name__ == "__main__":
    main()
