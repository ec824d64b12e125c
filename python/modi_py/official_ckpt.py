"""Writers of OFFICIAL-FORMAT MoDi files, for the importer's tests (reference §5.1-5.3).

- `write_official_checkpoint(path, ...)`: a `torch.save` dict {'g_ema', 'g', 'd', 'g_optim', 'd_optim', 'args',
  'mean_joints', 'std_joints'} with the official key names/shapes (G from `reference.OfficialGenerator`, D built to
  the §5.3 key layout with real masks/scales and random weights), real `torch.optim.Adam` state dicts (one step
  taken), `args` a pickled `argparse.Namespace`, `mean_joints`/`std_joints` float64 NumPy (1, J, 4, 1). Zip or legacy
  (`_use_new_zipfile_serialization=False`) serialisation.
- `write_edge_rot_data(path, ...)`: an official-style `edge_rot_data.npy`: `np.save` of an object array of dicts
  with rot_edge_no_root (T, J-1, 4), rot_root (T, 4), pos_root (T, 3), offsets_no_root (J-1, 3), offset_root (3),
  parents_with_root (J), names_with_root (J). Optionally the rotations are pickled as `Motion.Quaternions` objects
  (as the official preprocessing may do) and the names carry the `mixamorig:` prefix.
"""

from __future__ import annotations

import argparse
import os
import sys
import types

import numpy as np
import torch

from .hierarchy import JASPER_FEET, JASPER_NAMES, JASPER_OFFSETS_CM, JASPER_PARENTS, build_hierarchy
from .reference import OFFICIAL_CHANNELS, OFFICIAL_FRAMES, OfficialGenerator, perturb_

__all__ = ["official_args", "discriminator_state", "write_official_checkpoint", "write_edge_rot_data",
           "make_official_checkpoint"]


def official_args(path: str = "./data/edge_rot_data.npy", **overrides) -> argparse.Namespace:
    """The training `args` of the published configuration (reference §3.0, §5.1), with overrides."""
    a = dict(skeleton=True, entity="Edge", glob_pos=True, joints_pool=False, conv3=True, conv3fast=False,
             foot=True, normalize=True, axis_up=1, use_velocity=True, rotation_repr="quaternion", latent=512,
             n_mlp=8, n_inplace_conv=2, n_frames_dataset=64, channel_multiplier=2, path=path, character="jasper",
             v2_contact_loss=True, batch=16, iter=80000, lr=0.002, r1=10, path_regularize=2, mixing=0.9,
             g_reg_every=4, d_reg_every=16)
    a.update(overrides)
    return argparse.Namespace(**a)


def _conv_entry(sd: dict, prefix: str, O: int, C: int, affectors: list, ja: int, jb: int, U: int, g):
    w = torch.randn(O, C, ja, jb, U, generator=g)
    mask = torch.zeros_like(w)
    for a, bs in enumerate(affectors):
        mask[:, :, a, bs, :] = 1
    fan_in = mask.sum([1, 3, 4], keepdim=True)[:1]
    sd[f"{prefix}.weight"] = w
    sd[f"{prefix}.mask"] = mask
    sd[f"{prefix}.scale"] = 1 / fan_in ** 0.5


def discriminator_state(parents: list, feet: list, channels: list, frames: list, seed: int = 0) -> dict:
    """A random official Discriminator state dict (n_inplace_conv = 2), key layout of reference §4.1/§5.3."""
    g = torch.Generator().manual_seed(seed)
    levels = build_hierarchy(parents, feet)
    L = len(levels)
    J = [lv.entities for lv in levels]
    blur = torch.tensor([[1.0, 3.0, 3.0, 1.0]]) / 8
    sd = {}
    _conv_entry(sd, "convs.0.0", channels[-1], 4, [[j] for j in range(J[-1])], J[-1], J[-1], 1, g)
    sd["convs.0.1.bias"] = torch.zeros(channels[-1])
    for n, i in enumerate(range(L - 1, 0, -1), start=1):
        cin, cout = channels[i], channels[i - 1]
        for k in range(2):
            _conv_entry(sd, f"convs.{n}.convs.{k}.0", cin, cin, levels[i].neighbours, J[i], J[i], 3, g)
            sd[f"convs.{n}.convs.{k}.1.bias"] = torch.zeros(cin)
        sd[f"convs.{n}.convs.2.0.kernel"] = blur.clone()
        _conv_entry(sd, f"convs.{n}.convs.2.1", cout, cin, levels[i].pool, J[i - 1], J[i], 3, g)
        sd[f"convs.{n}.convs.2.2.bias"] = torch.zeros(cout)
        sd[f"convs.{n}.skip.0.kernel"] = blur.clone()
        _conv_entry(sd, f"convs.{n}.skip.1", cout, cin, [[p[-1]] for p in levels[i].pool], J[i - 1], J[i], 1, g)
    _conv_entry(sd, "final_conv.0", channels[0], channels[0] + 1, levels[0].neighbours, J[0], J[0], 3, g)
    sd["final_conv.1.bias"] = torch.zeros(channels[0])
    sd["final_linear.0.weight"] = torch.randn(channels[0], channels[0] * J[0] * frames[0], generator=g)
    sd["final_linear.0.bias"] = torch.zeros(channels[0])
    sd["final_linear.1.weight"] = torch.randn(1, channels[0], generator=g)
    sd["final_linear.1.bias"] = torch.zeros(1)
    return sd


def _adam_state(params: list, lr: float, betas: tuple, seed: int) -> dict:
    """A real Adam state dict after one step with random gradients."""
    g = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(params, lr=lr, betas=betas)
    for p in params:
        p.grad = torch.randn(p.shape, generator=g)
    opt.step()
    return opt.state_dict()


def make_official_checkpoint(*, parents=JASPER_PARENTS, feet=JASPER_FEET, channels=OFFICIAL_CHANNELS,
                             frames=OFFICIAL_FRAMES, seed: int = 0, args_overrides: dict = None):
    """Build the checkpoint dict and return (ckpt, g_ema module)."""
    torch.manual_seed(seed)
    g_ema = perturb_(OfficialGenerator(parents, feet, channels, frames), seed + 1)
    g = perturb_(OfficialGenerator(parents, feet, channels, frames), seed + 2)
    d_sd = discriminator_state(parents, feet, channels, frames, seed + 3)
    J = g_ema.levels[-1].entities
    n_contacts = len(g_ema.levels[-1].contact_entities)
    rs = np.random.RandomState(seed + 4)
    mean = rs.randn(1, J, 4, 1) * 0.3
    std = rs.rand(1, J, 4, 1) + 0.2
    mean[:, J - n_contacts:] = 0  # contact entities are not normalised
    std[:, J - n_contacts:] = 1
    g_params = [p for p in g.parameters() if p.requires_grad]
    d_params = [torch.nn.Parameter(v.clone()) for k, v in d_sd.items()
                if not (k.endswith(".mask") or k.endswith(".scale") or k.endswith(".kernel"))]
    ckpt = {
        "g": g.state_dict(),
        "d": d_sd,
        "g_ema": g_ema.state_dict(),
        "g_optim": _adam_state(g_params, 0.002 * 4 / 5, (0.0, 0.99 ** (4 / 5)), seed + 5),
        "d_optim": _adam_state(d_params, 0.002 * 16 / 17, (0.0, 0.99 ** (16 / 17)), seed + 6),
        "args": official_args(**(args_overrides or {})),
        "mean_joints": mean.astype(np.float64),
        "std_joints": std.astype(np.float64),
    }
    return ckpt, g_ema


def write_official_checkpoint(path: str, *, legacy: bool = False, ckpt: dict = None, **kwargs):
    """Write an official-format checkpoint (zip, or legacy with legacy=True). Returns (ckpt dict, g_ema module or
    None when `ckpt` is given)."""
    g_ema = None
    if ckpt is None:
        ckpt, g_ema = make_official_checkpoint(**kwargs)
    torch.save(ckpt, path, _use_new_zipfile_serialization=not legacy)
    return ckpt, g_ema


class _Quaternions:
    """Stand-in with the module path of MoDi's `Motion.Quaternions.Quaternions` (only used while pickling)."""

    def __init__(self, qs):
        self.qs = qs


def write_edge_rot_data(path: str, *, names=JASPER_NAMES, parents=JASPER_PARENTS, offsets_cm=JASPER_OFFSETS_CM,
                        n_clips: int = 2, frames: int = 64, mixamo_prefix: bool = False,
                        quaternion_objects: bool = False, seed: int = 0) -> list:
    """Write an official-style edge_rot_data.npy (object array of per-clip dicts); returns the list of dicts.

    quaternion_objects=True pickles the rotations as `Motion.Quaternions.Quaternions` objects holding `.qs`, so
    loading needs MoDi's `Motion` package (or the importer's `RestrictedUnpickler`, which stubs it).
    """
    rs = np.random.RandomState(seed)
    J = len(names)
    off = np.asarray(offsets_cm, dtype=np.float64)
    nm = np.array([("mixamorig:" + n) if mixamo_prefix else n for n in names])
    clips = []
    for _ in range(n_clips):
        q = rs.randn(frames, J, 4)
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        rot_edge, rot_root = q[:, 1:], q[:, 0]
        if quaternion_objects:
            rot_edge, rot_root = _Quaternions(rot_edge), _Quaternions(rot_root)
        clips.append({"rot_edge_no_root": rot_edge, "rot_root": rot_root,
                      "pos_root": np.cumsum(rs.randn(frames, 3), 0), "offsets_no_root": off[1:].copy(),
                      "offset_root": off[0].copy(), "parents_with_root": np.array(parents),
                      "names_with_root": nm})
    arr = np.empty(len(clips), dtype=object)
    arr[:] = clips
    saved = {}
    if quaternion_objects:
        pkg = types.ModuleType("Motion")
        mod = types.ModuleType("Motion.Quaternions")
        for k in ("Motion", "Motion.Quaternions"):
            saved[k] = sys.modules.get(k)
        _Quaternions.__module__ = "Motion.Quaternions"
        _Quaternions.__qualname__ = _Quaternions.__name__ = "Quaternions"
        mod.Quaternions = _Quaternions
        pkg.Quaternions = mod
        sys.modules["Motion"], sys.modules["Motion.Quaternions"] = pkg, mod
    try:
        tmp = path + ".tmp.npy"
        np.save(tmp, arr, allow_pickle=True)
        os.replace(tmp, path)
    finally:
        if quaternion_objects:
            _Quaternions.__module__ = __name__
            _Quaternions.__qualname__ = _Quaternions.__name__ = "_Quaternions"
            for k, v in saved.items():
                if v is None:
                    sys.modules.pop(k, None)
                else:
                    sys.modules[k] = v
    return clips
