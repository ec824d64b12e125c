"""Writers of OFFICIAL-FORMAT MoDi files, for the importer's tests (spec §5.1-5.3).

- `write_official_checkpoint(path, ...)`: a `torch.save` dict {'g_ema', 'g', 'd', 'g_optim', 'd_optim', 'args',
  'mean_joints', 'std_joints'} with the official key names/shapes (G from `reference.OfficialGenerator`, D built to
  the §5.3 key layout with real masks/scales and random weights), real `torch.optim.Adam` state dicts (one step
  taken), `args` a pickled `argparse.Namespace`, `mean_joints`/`std_joints` float64 NumPy (1, J, 4, 1). Zip or legacy
  (`_use_new_zipfile_serialization=False`) serialisation.
- `write_edge_rot_data(path, ...)`: an official-style `edge_rot_data.npy`: `np.save` of an object array of dicts
  with rot_edge_no_root (T, J-1, 4), rot_root (T, 4), pos_root (T, 3), offsets_no_root (J-1, 3), offset_root (3),
  parents_with_root (J), names_with_root (J). Optionally the rotations are pickled as `Motion.Quaternions` objects
  (as the official preprocessing may do) and the names carry the `mixamorig:` prefix.
- `write_official_encoder_checkpoint(path, ...)`: the official `train_encoder.py` file {'e', 'e_optim', 'args'}:
  'e' the state dict of `reference.OfficialEncoder` (the Discriminator class with n_inplace_conv = 1 and a
  latent_predictor), 'e_optim' a real Adam state dict (one step taken, lr 0.002·16/17, betas (0, 0.99^(16/17))),
  'args' an argparse.Namespace carrying the published quirk n_inplace_conv = 2 (inherited from the generator's
  options although the encoder is built with 1), encoder_latent_rec_idx 4, n_latent_predict 14, n_frames 0,
  ckpt_existing, the loss weights. Zip or legacy serialisation.
- `write_encoder_case(out_dir, legacy=False)` (also `python3 -m modi_py.official_ckpt encoder-case OUT_DIR
  [--legacy]`, for the Rust CLI's import test): OUT_DIR/{G.pt, E.pt, edge_rot_data.npy, x.npy, wplus.npy,
  wplus_prefix16.npy, wplus_inbetween16.npy, case.json}; the W+ computed by the official-layout encoder in float64.
"""

from __future__ import annotations

import argparse
import os
import sys
import types

import numpy as np
import torch

from .atomic import atomic_open, write_json
from .hierarchy import JASPER_FEET, JASPER_NAMES, JASPER_OFFSETS_CM, JASPER_PARENTS, build_hierarchy
from .reference import (OFFICIAL_CHANNELS, OFFICIAL_FRAMES, OfficialEncoder, OfficialGenerator,
                        apply_frame_mask, perturb_, perturb_encoder_)

__all__ = ["official_args", "discriminator_state", "write_official_checkpoint", "write_edge_rot_data",
           "make_official_checkpoint", "official_encoder_args", "make_official_encoder_checkpoint",
           "write_official_encoder_checkpoint", "write_encoder_case", "ENCODER_CASE"]


def official_args(path: str = "./data/edge_rot_data.npy", **overrides) -> argparse.Namespace:
    """The training `args` of the published configuration (spec §3.0, §5.1), with overrides."""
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
    """A random official Discriminator state dict (n_inplace_conv = 2), key layout of spec §4.1/§5.3."""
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
        with atomic_open(path, "wb") as f:  # a file object: np.save appends no .npy to it
            np.save(f, arr, allow_pickle=True)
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


# ---------------------------------------------------------------------------------------------------------------
# Encoder checkpoints (train_encoder.py)
# ---------------------------------------------------------------------------------------------------------------

def official_encoder_args(ckpt_existing: str = "checkpoint/079999.pt", **overrides) -> argparse.Namespace:
    """The `args` of an official train_encoder.py run (spec §4.2, §4.4, §5.3): the generator's options (with
    the published quirk n_inplace_conv = 2) plus the encoder's; overrides replace any of them."""
    a = vars(official_args()).copy()
    a.update(encoder_latent_rec_idx=4, n_latent_predict=14, n_frames=0, ckpt_existing=ckpt_existing,
             lambda_rec=10.0, lambda_pos=1.0, lambda_contact=1000.0, lambda_global_pos=20.0, lambda_disc=0.0,
             lambda_foot=0.0, lambda_reg=0.0, use_local_pos=1, noise_level=0.0, lr=0.002, batch=16, iter=80000,
             model_name="encoder")
    a.update(overrides)
    return argparse.Namespace(**a)


def make_official_encoder_checkpoint(*, parents=JASPER_PARENTS, feet=JASPER_FEET, channels=OFFICIAL_CHANNELS,
                                     frames=OFFICIAL_FRAMES, latent: int = 512, n_latent: int = None,
                                     hidden: int = None, latent_rec_idx: int = 4, seed: int = 0,
                                     args_overrides: dict = None):
    """Build an official encoder checkpoint dict; returns (ckpt, encoder module (float32, random weights, random
    biases))."""
    torch.manual_seed(seed)
    enc = perturb_encoder_(OfficialEncoder(parents, feet, channels, frames, latent=latent, n_latent=n_latent,
                                           latent_rec_idx=latent_rec_idx, hidden=hidden), seed + 1)
    params = list(enc.parameters())  # the official optimiser takes encoder.parameters(), masks/scales included
    opt = torch.optim.Adam(params, lr=0.002 * 16 / 17, betas=(0.0, 0.99 ** (16 / 17)))
    g = torch.Generator().manual_seed(seed + 2)
    snapshot = {k: v.clone() for k, v in enc.state_dict().items()}
    for p in params:
        if p.requires_grad:
            p.grad = torch.randn(p.shape, generator=g)
    opt.step()  # a real state (exp_avg, exp_avg_sq, step) for the trainable tensors
    enc.load_state_dict(snapshot)  # keep the weights the W+ references are computed with
    over = dict(encoder_latent_rec_idx=latent_rec_idx, n_latent_predict=enc.n_latent, latent=latent)
    over.update(args_overrides or {})
    ckpt = {"e": enc.state_dict(), "e_optim": opt.state_dict(), "args": official_encoder_args(**over)}
    return ckpt, enc


def write_official_encoder_checkpoint(path: str, *, legacy: bool = False, ckpt: dict = None, **kwargs):
    """Write an official train_encoder.py checkpoint (zip, or legacy with legacy=True). Returns (ckpt dict, encoder
    module or None when `ckpt` is given)."""
    enc = None
    if ckpt is None:
        ckpt, enc = make_official_encoder_checkpoint(**kwargs)
    torch.save(ckpt, path, _use_new_zipfile_serialization=not legacy)
    return ckpt, enc


#: The CLI import case: Jasper topology, generator and encoder channels [16, 8, 8, 8, 4], latent 512 (the official
#: generator checkpoint size the importer expects), n_latent 14, a small predictor, B = 4.
ENCODER_CASE = dict(channels=[16, 8, 8, 8, 4], latent=512, hidden=64, batch=4, g_seed=31, e_seed=37, x_seed=41,
                    mask_k=16)


def _save_npy(path: str, a: np.ndarray) -> None:
    with atomic_open(path, "wb") as f:
        np.save(f, np.ascontiguousarray(a, dtype=np.float32))


def write_encoder_case(out_dir: str, legacy: bool = False) -> dict:
    """Write the files of the Rust CLI's encoder-import test into out_dir (created if missing):
    G.pt (official generator checkpoint), E.pt (official encoder checkpoint; legacy serialisation for both with
    legacy=True), edge_rot_data.npy (Jasper topology, `mixamorig:` names, `Motion.Quaternions` objects),
    x.npy (B=4, 4, 23, 64) float32 normalised input ~ N(0, 1), wplus.npy / wplus_prefix16.npy /
    wplus_inbetween16.npy (B, 14, 512) float32 = the official-layout encoder in float64 on x (no mask, prefix 16,
    in-between 16), case.json (sizes, seeds, file list). Returns the case.json object."""
    c = ENCODER_CASE
    os.makedirs(out_dir, exist_ok=True)
    g_ckpt, _ = make_official_checkpoint(channels=c["channels"], seed=c["g_seed"])
    torch.save(g_ckpt, os.path.join(out_dir, "G.pt"), _use_new_zipfile_serialization=not legacy)
    e_ckpt, enc = make_official_encoder_checkpoint(channels=c["channels"], latent=c["latent"], hidden=c["hidden"],
                                                   seed=c["e_seed"], args_overrides={"ckpt_existing": "G.pt"})
    torch.save(e_ckpt, os.path.join(out_dir, "E.pt"), _use_new_zipfile_serialization=not legacy)
    write_edge_rot_data(os.path.join(out_dir, "edge_rot_data.npy"), mixamo_prefix=True, quaternion_objects=True)
    J = enc.levels[-1].entities
    T = enc.frames[-1]
    x = torch.randn(c["batch"], 4, J, T, generator=torch.Generator().manual_seed(c["x_seed"])).float()
    _save_npy(os.path.join(out_dir, "x.npy"), x.numpy())
    e64 = enc.double()
    outs = {}
    with torch.no_grad():
        for tag, kw in (("wplus", {}), (f"wplus_prefix{c['mask_k']}", {"prefix": c["mask_k"]}),
                        (f"wplus_inbetween{c['mask_k']}", {"inbetween": c["mask_k"]})):
            outs[tag] = e64(apply_frame_mask(x.double(), **kw))
            _save_npy(os.path.join(out_dir, f"{tag}.npy"), outs[tag].numpy())
    info = {"description": "encoder import case for the Rust CLI test (modi_py.official_ckpt encoder-case)",
            "legacy_serialisation": bool(legacy), "skeleton": "jasper", "generator_channels": c["channels"],
            "encoder_channels": c["channels"], "latent": c["latent"], "n_latent": enc.n_latent,
            "hidden": c["hidden"], "latent_rec_idx": enc.latent_rec_idx, "batch": c["batch"],
            "input_shape": list(x.shape), "wplus_shape": list(outs["wplus"].shape),
            "masks": {"wplus": "none", f"wplus_prefix{c['mask_k']}": f"prefix:{c['mask_k']}",
                      f"wplus_inbetween{c['mask_k']}": f"inbetween:{c['mask_k']}"},
            "wplus_max_abs": float(outs["wplus"].abs().max()),
            "seeds": {k: c[k] for k in ("g_seed", "e_seed", "x_seed")},
            "files": ["G.pt", "E.pt", "edge_rot_data.npy", "x.npy"] + [f"{k}.npy" for k in outs] + ["case.json"]}
    write_json(os.path.join(out_dir, "case.json"), info, indent=1)
    return info


#: the discriminator-import case: official-size trunk at small channels, B = 8 (two stddev groups of 4)
DISCRIMINATOR_CASE = dict(channels=[16, 8, 8, 8, 4], batch=8, g_seed=53, bias_seed=59, x_seed=61)


def write_discriminator_case(out_dir: str, legacy: bool = False) -> dict:
    """Write the files of the Rust CLI's discriminator-import test into out_dir: G.pt (an official train.py
    checkpoint whose `d` has random biases as well as random weights), edge_rot_data.npy, x.npy (B = 8, 4, 23, 64)
    float32 ~ N(0, 1), logits.npy (8,) = the official Discriminator (`reference.OfficialDiscriminator` loaded from
    the checkpoint's `d`) in float64 on x in one call (stddev groups of 4), case.json. Returns the case.json object."""
    from .reference import OfficialDiscriminator
    c = DISCRIMINATOR_CASE
    os.makedirs(out_dir, exist_ok=True)
    ckpt, _ = make_official_checkpoint(channels=c["channels"], seed=c["g_seed"])
    g = torch.Generator().manual_seed(c["bias_seed"])
    for k, v in ckpt["d"].items():
        if k.endswith(".bias"):
            ckpt["d"][k] = 0.1 * torch.randn(v.shape, generator=g)
    torch.save(ckpt, os.path.join(out_dir, "G.pt"), _use_new_zipfile_serialization=not legacy)
    write_edge_rot_data(os.path.join(out_dir, "edge_rot_data.npy"), mixamo_prefix=True, quaternion_objects=True)
    d = OfficialDiscriminator(JASPER_PARENTS, JASPER_FEET, c["channels"], OFFICIAL_FRAMES)
    d.load_state_dict(ckpt["d"])
    J = d.levels[-1].entities
    x = torch.randn(c["batch"], 4, J, OFFICIAL_FRAMES[-1], generator=torch.Generator().manual_seed(c["x_seed"])).float()
    _save_npy(os.path.join(out_dir, "x.npy"), x.numpy())
    with torch.no_grad():
        logits = d.double()(x.double()).reshape(-1)
    _save_npy(os.path.join(out_dir, "logits.npy"), logits.numpy())
    info = {"description": "discriminator import case for the Rust CLI test (modi_py.official_ckpt discriminator-case)",
            "legacy_serialisation": bool(legacy), "skeleton": "jasper", "channels": c["channels"],
            "batch": c["batch"], "stddev_group": 4, "input_shape": list(x.shape),
            "logits_max_abs": float(logits.abs().max()), "seeds": {k: c[k] for k in ("g_seed", "bias_seed", "x_seed")},
            "files": ["G.pt", "edge_rot_data.npy", "x.npy", "logits.npy", "case.json"]}
    write_json(os.path.join(out_dir, "case.json"), info, indent=1)
    return info


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Write official-format MoDi test files.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("encoder-case", help="G.pt, E.pt, edge_rot_data.npy, x.npy and the W+ references")
    e.add_argument("out_dir")
    e.add_argument("--legacy", action="store_true", help="legacy (non-zip) torch serialisation for G.pt and E.pt")
    dc = sub.add_parser("discriminator-case", help="G.pt (with d), edge_rot_data.npy, x.npy and the official logits")
    dc.add_argument("out_dir")
    dc.add_argument("--legacy", action="store_true", help="legacy (non-zip) torch serialisation for G.pt")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    write = write_encoder_case if a.cmd == "encoder-case" else write_discriminator_case
    info = write(a.out_dir, legacy=a.legacy)
    print(f"wrote {', '.join(info['files'])} to {a.out_dir}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
