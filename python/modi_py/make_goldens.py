"""Write the golden files under tests/golden/ for the Rust side (see tests/golden/README.md).

    python3 -m modi_py.make_goldens [--out tests/golden]      (run from python/, or with python/ on PYTHONPATH)

Writes:
- hierarchy_jasper.json, hierarchy_bandai.json (modi_py.hierarchy), rng.json (modi_py.rng);
- model_small.safetensors: OUR format, converted from a random OFFICIAL-layout reference generator
  (`reference.OfficialGenerator`, Jasper topology, channels [16, 8, 8, 8, 4], frames [4, 8, 16, 32, 64], latent 128,
  8 mapping layers, random biases and random normalisation, real Jasper names/offsets);
- forward_small.safetensors + forward_small_layers.safetensors: inputs, per-layer intermediates and outputs for
  B = 3, computed with the official-layout reference in float64 and stored as float32 (tensor names in README.md;
  `{layer}.input` / `{layer}.pre_demod` are in the `_layers` file so that each file stays below 1 MiB);
- model_bandai_tiny.safetensors + forward_bandai_tiny(_layers).safetensors: the same for the Bandai skeleton (19 joints,
  J = 22 at the finest level), channels [8, 4, 4, 4, 2], latent 64.

- encoder goldens (MODEL_FORMAT.md §6): model_bandai_tiny_encoder.safetensors = the model_bandai_tiny generator
  (same tensors) + the encoder section converted from a random OFFICIAL-layout encoder (`reference.OfficialEncoder`,
  channels [8, 4, 4, 4, 2], hidden 32, random biases), and encode_bandai_tiny.safetensors: the input (B = 3, random
  N(0, 1), normalised), per-stage intermediates and W+ without a mask, with prefix:16 and with inbetween:16,
  computed with the official-layout encoder in float64 and stored as float32; model_small_encoder.safetensors +
  encode_small.safetensors: the same for Jasper with a SEPARATE smaller generator (model_small's config with
  latent 64 instead of 128, so that generator + encoder stay below 1 MiB) and encoder channels [16, 8, 8, 6, 4]
  (deliberately not the generator's), hidden 32.

- discriminator goldens (MODEL_FORMAT.md §7): model_bandai_tiny_discriminator.safetensors = the model_bandai_tiny
  generator + the discriminator section converted from a random OFFICIAL-layout discriminator
  (`reference.OfficialDiscriminator`, n_inplace_conv 2, channels [8, 4, 4, 4, 2], random biases), and
  discriminate_bandai_tiny.safetensors: the input (B = 8, random N(0, 1)), the full trace and the logits of the
  B = 8 call, and the logits of the first 4 / 3 / 1 samples scored alone, computed with the official-layout
  discriminator in float64 and stored as float32; model_small_discriminator.safetensors +
  discriminate_small.safetensors (+ discriminate_small_layers.safetensors with the keep-conv outputs, to stay
  below 1 MiB): the same for Jasper with the SMALL_FOR_ENCODER generator and discriminator channels
  [16, 8, 8, 6, 4].

- replicate time-padding goldens (MODEL_FORMAT.md "time_padding", version 4): model_bandai_tiny_replicate.safetensors
  = a random `nets.Generator(time_padding="replicate")` (the TRAINER's generator, not the official layout: the
  official code has no replicate padding) with the Bandai tiny config (channels [8, 4, 4, 4, 2], latent 64, random
  biases, modulation biases, constant and normalisation), exported with `Generator.make_meta` (key
  `"time_padding": "replicate"`, version 4), and forward_bandai_tiny_replicate(_layers).safetensors: the tensors of
  the forward goldens above (same names and layouts), computed with that nets.Generator in float64 (its parameters
  loaded from the float32 file in float64, so it is the exact forward of the file) and stored as float32.

The latent size is 128/64 rather than 512 so that each file stays below 1 MiB (8 mapping layers of 512 x 512
floats alone are 8 MiB); nothing in the format or the math depends on 512. Every file is written atomically and
checked to be < 1 MiB. Everything is deterministic (fixed seeds, CPU).
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np
import torch

from . import hierarchy as H
from .atomic import atomic_path, write_json
from . import model_format as mf
from . import nets
from . import reference as R
from . import rng

MAX_BYTES = 1 << 20

SMALL = dict(tag="small", names=H.JASPER_NAMES, parents=H.JASPER_PARENTS, offsets=H.JASPER_OFFSETS_CM,
             feet=["LeftFoot", "RightFoot"], channels=[16, 8, 8, 8, 4], latent=128, seed=1234)
BANDAI_TINY = dict(tag="bandai_tiny", names=H.BANDAI_NAMES, parents=H.BANDAI_PARENTS, offsets=None,
                   feet=["Foot_L", "Foot_R"], channels=[8, 4, 4, 4, 2], latent=64, seed=4321)
#: the Jasper generator of the encoder golden: model_small's config with latent 64 (128 would make generator +
#: encoder exceed 1 MiB)
SMALL_FOR_ENCODER = dict(SMALL, tag="small_encoder", latent=64)
ENC_BANDAI_TINY = dict(tag="bandai_tiny", gen=BANDAI_TINY, channels=[8, 4, 4, 4, 2], hidden=32, seed=777)
ENC_SMALL = dict(tag="small", gen=SMALL_FOR_ENCODER, channels=[16, 8, 8, 6, 4], hidden=32, seed=888)
ENC_MASK_K = 16
#: discriminator goldens (MODEL_FORMAT.md §7): `layers` moves the keep-conv outputs to a second file (the small
#: case's full B = 8 trace is ~1.4 MB, over the 1 MiB limit)
DISC_BANDAI_TINY = dict(tag="bandai_tiny", gen=BANDAI_TINY, channels=[8, 4, 4, 4, 2], seed=2024, layers=False)
DISC_SMALL = dict(tag="small", gen=SMALL_FOR_ENCODER, channels=[16, 8, 8, 6, 4], seed=2025, layers=True)
DISC_BATCH = 8
DISC_SUBSETS = (4, 3, 1)  # logits_first{n}: the first n samples scored alone (G = 4, 3, 1)
#: the replicate time-padding golden: the Bandai tiny config as a random nets.Generator (the trainer's code) that pads
#: time by replicating the edge frames (MODEL_FORMAT.md "time_padding": "replicate", version 4)
BANDAI_TINY_REPLICATE = dict(BANDAI_TINY, tag="bandai_tiny_replicate", seed=4444, time_padding="replicate")
FRAMES = [4, 8, 16, 32, 64]
BATCH = 3
PSI = 0.7
INJECT = 5
Z_SEED, Z2_SEED, MEAN_SEED, MEAN_COUNT = 7, 100, 1000, 256
ROWS_SEED = 500  # z of the all-rows-differ W+ case: seeds 500 .. 500 + B * n_latent - 1


def _bandai_offsets(parents) -> np.ndarray:
    """Plausible Bandai offsets in cm (bones along local +X as in the dataset's rest pose)."""
    rs = np.random.RandomState(5)
    off = np.zeros((len(parents), 3))
    off[1:, 0] = 10 + 20 * rs.rand(len(parents) - 1)
    off[1:, 1:] = rs.randn(len(parents) - 1, 2)
    return off


def build_case(cfg: dict):
    """Returns (g64 official reference in float64, tensors (our format, float32), meta)."""
    torch.manual_seed(cfg["seed"])
    feet_idx = sorted(cfg["names"].index(f) for f in cfg["feet"])
    g = R.OfficialGenerator(cfg["parents"], feet_idx, cfg["channels"], FRAMES, style_dim=cfg["latent"])
    R.perturb_(g, cfg["seed"] + 1)
    J = g.levels[-1].entities
    rs = np.random.RandomState(cfg["seed"] + 2)
    mean, std = rs.randn(J, 4) * 0.5, rs.rand(J, 4) + 0.1
    offsets = cfg["offsets"] if cfg["offsets"] is not None else _bandai_offsets(cfg["parents"])
    tensors, meta = R.official_to_modi(
        g.state_dict(), joint_names=cfg["names"], parents=cfg["parents"], offsets=offsets, offset_unit="cm",
        foot_joints=cfg["feet"], mean=mean, std=std, fps=30.0, name=f"golden-{cfg['tag']}",
        provenance={"source": "modi_py.make_goldens: random official-layout reference generator",
                    "training_data": "none (random weights)", "licence": "MIT OR Apache-2.0",
                    "iterations": 0, "notes": f"seed {cfg['seed']}"})
    return g.double(), tensors, meta


def forward_case(g64, meta) -> dict:
    """All golden tensors (float64 torch) for one model, computed with the official-layout reference."""
    D = meta["latent_dim"]
    z = torch.from_numpy(rng.z_for_seeds(Z_SEED, BATCH, D)).double()
    z2 = torch.from_numpy(rng.z_for_seeds(Z2_SEED, BATCH, D)).double()
    zm = torch.from_numpy(rng.z_for_seeds(MEAN_SEED, MEAN_COUNT, D)).double()
    out = {"z": z}
    trace = {}
    with torch.no_grad():
        w = g64.style(z)
        motion, wplus = g64([z], trace=trace)
        out.update(w=w, wplus=wplus, output=motion)
        out.update(trace)
        mean_latent = g64.mean_latent(zm)  # (1, D)
        t_out, _ = g64([z], truncation=PSI, truncation_latent=mean_latent)
        out.update({"trunc.psi": torch.tensor([PSI], dtype=torch.float64), "trunc.mean_latent": mean_latent[0],
                    "trunc.output": t_out})
        m_out, _ = g64([z, z2], inject_index=INJECT)
        out.update({"mix.z2": z2, "mix.inject_index": torch.tensor([float(INJECT)], dtype=torch.float64),
                    "mix.output": m_out})
        # a W+ whose rows all differ (each the mapping of its own z): tells which row each layer reads; with the
        # values of every sub-motion (coarse -> fine)
        n = meta["n_latent"]
        zr = torch.from_numpy(rng.z_for_seeds(ROWS_SEED, BATCH * n, D)).double()
        wp = g64.style(zr).reshape(BATCH, n, D)
        subs, _ = g64([wp], input_is_latent=True, return_sub_motions=True)
        out.update({"rows.wplus": wp, "rows.output": subs[-1]})
        out.update({f"rows.sub.{l}": m for l, m in enumerate(subs)})
    return out


def _save_atomic(path: str, arrays: dict, metadata: dict) -> None:
    from safetensors.numpy import save_file
    with atomic_path(path) as tmp:
        save_file(arrays, tmp, metadata=metadata)


def _is_layer_tensor(name: str) -> bool:
    return name.endswith(".input") or name.endswith(".pre_demod")


def _write_forward_files(out_dir: str, tag: str, tensors: dict, meta: dict, gold: dict, oracle: str,
                         desc_model_suffix: str = "", extra: dict | None = None) -> tuple:
    """Write model_{tag}.safetensors and the golden forward split in two (forward_{tag}.safetensors, and
    forward_{tag}_layers.safetensors with `{layer}.input` / `{layer}.pre_demod`, so that each stays below 1 MiB),
    gold stored as float32. Returns (model path, forward path, layers path, the float32 arrays)."""
    model_p = os.path.join(out_dir, f"model_{tag}.safetensors")
    fwd_p = os.path.join(out_dir, f"forward_{tag}.safetensors")
    lay_p = os.path.join(out_dir, f"forward_{tag}_layers.safetensors")
    mf.write_model(model_p, tensors, meta)
    arrays = {k: np.ascontiguousarray(v.numpy().astype(np.float32)) for k, v in gold.items()}
    desc = (f"MoDi golden forward for {os.path.basename(model_p)}{desc_model_suffix}, B={BATCH}, {oracle}; "
            "see tests/golden/README.md")
    # one metadata key only: safetensors serialises the metadata map in hash order (bytes would not be stable)
    md = {"golden": json.dumps({"description": desc, "model": os.path.basename(model_p), "batch": BATCH,
                                "psi": PSI, "inject_index": INJECT, "z_seed": Z_SEED, "z2_seed": Z2_SEED,
                                "rows_seed": ROWS_SEED, "mean_latent_seeds": [MEAN_SEED, MEAN_COUNT],
                                **(extra or {})}, sort_keys=True)}
    _save_atomic(fwd_p, {k: v for k, v in arrays.items() if not _is_layer_tensor(k)}, md)
    _save_atomic(lay_p, {k: v for k, v in arrays.items() if _is_layer_tensor(k)}, md)
    return model_p, fwd_p, lay_p, arrays


def write_case(cfg: dict, out_dir: str) -> dict:
    """Write model_{tag}.safetensors, forward_{tag}.safetensors (latents, styles, layer outputs, skips, outputs,
    truncation and mixing cases) and forward_{tag}_layers.safetensors (`{layer}.input`, `{layer}.pre_demod`); the
    forward goldens are split in two so that each file stays below 1 MiB. Returns a summary (errors, sizes)."""
    g64, tensors, meta = build_case(cfg)
    gold = forward_case(g64, meta)
    model_p, fwd_p, lay_p, arrays = _write_forward_files(
        out_dir, cfg["tag"], tensors, meta, gold, "official-layout reference in float64 stored as float32")
    # sanity: our gathered forward on the stored float32 model (in float64) reproduces the goldens
    with torch.no_grad():
        ours, _ = mf.forward_gathered(tensors, meta, gold["wplus"], dtype=torch.float64)
        ours_rows, _ = mf.forward_gathered(tensors, meta, gold["rows.wplus"], dtype=torch.float64)
    err = max((ours - gold["output"]).abs().max().item(), (ours_rows - gold["rows.output"]).abs().max().item())
    sizes = {p: os.path.getsize(p) for p in (model_p, fwd_p, lay_p)}
    for p, s in sizes.items():
        if s >= MAX_BYTES:
            raise RuntimeError(f"{p} is {s} bytes, over the 1 MiB golden limit")
    return {"model": model_p, "forward": fwd_p, "layers": lay_p, "gathered_vs_reference_err": err,
            "sizes": sizes, "n_tensors": len(arrays)}


def build_encoder_case(ecfg: dict):
    """Returns (e64 official-layout encoder in float64, tensors + meta of the generator-with-encoder model file)."""
    cfg = ecfg["gen"]
    _, tensors, meta = build_case(cfg)
    torch.manual_seed(ecfg["seed"])
    feet_idx = sorted(cfg["names"].index(f) for f in cfg["feet"])
    enc = R.OfficialEncoder(cfg["parents"], feet_idx, ecfg["channels"], FRAMES, latent=cfg["latent"],
                            hidden=ecfg["hidden"])
    R.perturb_encoder_(enc, ecfg["seed"] + 1)
    enc_t, enc_meta = R.official_encoder_to_modi(
        enc.state_dict(), meta,
        training={"iterations": 0, "mask": "none", "data": "none (random weights)",
                  "notes": f"modi_py.make_goldens: random official-layout encoder, seed {ecfg['seed']}"})
    tensors, meta = mf.with_encoder(tensors, meta, enc_t, enc_meta)
    return enc.double(), tensors, meta


def encode_case(e64, meta, seed: int) -> dict:
    """The encoder golden tensors (float64 torch): input, intermediates (no mask), wplus, wplus_prefix16,
    wplus_inbetween16."""
    lv = meta["levels"][-1]
    x = np.random.RandomState(seed).randn(BATCH, 4, lv["entities"], lv["frames"]).astype(np.float32)
    x = torch.from_numpy(x).double()  # the stored float32 values, exactly
    out = {"input": x}
    trace = {}
    with torch.no_grad():
        out["wplus"] = e64(x, trace=trace)
        out.update(trace)
        out[f"wplus_prefix{ENC_MASK_K}"] = e64.encode(x, prefix=ENC_MASK_K)
        out[f"wplus_inbetween{ENC_MASK_K}"] = e64.encode(x, inbetween=ENC_MASK_K)
    return out


def write_encoder_case(ecfg: dict, out_dir: str) -> dict:
    """Write model_{tag}_encoder.safetensors (generator + encoder, version 2) and encode_{tag}.safetensors.
    Returns a summary (our gathered encoder's error vs the goldens, sizes)."""
    e64, tensors, meta = build_encoder_case(ecfg)
    gold = encode_case(e64, meta, ecfg["seed"] + 2)
    tag = ecfg["tag"]
    model_p = os.path.join(out_dir, f"model_{tag}_encoder.safetensors")
    enc_p = os.path.join(out_dir, f"encode_{tag}.safetensors")
    mf.write_model(model_p, tensors, meta)
    arrays = {k: np.ascontiguousarray(v.numpy().astype(np.float32)) for k, v in gold.items()}
    desc = (f"MoDi encoder golden for {os.path.basename(model_p)}, B={BATCH}, official-layout encoder in float64 "
            "stored as float32; see tests/golden/README.md")
    md = {"golden": json.dumps({"description": desc, "model": os.path.basename(model_p), "batch": BATCH,
                                "input_seed": ecfg["seed"] + 2, "masks": {"wplus": "none",
                                f"wplus_prefix{ENC_MASK_K}": f"prefix:{ENC_MASK_K}",
                                f"wplus_inbetween{ENC_MASK_K}": f"inbetween:{ENC_MASK_K}"}}, sort_keys=True)}
    _save_atomic(enc_p, arrays, md)
    errs = {}
    with torch.no_grad():
        for k, mask in (("wplus", None), (f"wplus_prefix{ENC_MASK_K}", f"prefix:{ENC_MASK_K}"),
                        (f"wplus_inbetween{ENC_MASK_K}", f"inbetween:{ENC_MASK_K}")):
            ours = mf.encode_gathered(tensors, meta, gold["input"], mask=mask, dtype=torch.float64)
            errs[k] = (ours - gold[k]).abs().max().item()
    sizes = {p: os.path.getsize(p) for p in (model_p, enc_p)}
    for p, sz in sizes.items():
        if sz >= MAX_BYTES:
            raise RuntimeError(f"{p} is {sz} bytes, over the 1 MiB golden limit")
    return {"model": model_p, "encode": enc_p, "gathered_vs_reference_err": errs, "sizes": sizes,
            "n_tensors": len(arrays)}


def build_discriminator_case(dcfg: dict, dtype=np.float32):
    """Returns (d64 official-layout discriminator in float64, tensors + meta of the generator-with-discriminator
    model file). The discriminator is a random `reference.OfficialDiscriminator` (n_inplace_conv 2, seed
    dcfg['seed'], biases N(0, 0.3²) from `perturb_encoder_`); dtype=np.float64 keeps the conversion exact (tests)."""
    cfg = dcfg["gen"]
    _, tensors, meta = build_case(cfg)
    torch.manual_seed(dcfg["seed"])
    feet_idx = sorted(cfg["names"].index(f) for f in cfg["feet"])
    d = R.OfficialDiscriminator(cfg["parents"], feet_idx, dcfg["channels"], FRAMES)
    R.perturb_encoder_(d, dcfg["seed"] + 1)
    d_t, d_meta = R.official_discriminator_to_modi(
        d.state_dict(), meta, dtype=dtype,
        training={"iterations": 0, "data": "none (random weights)",
                  "notes": f"modi_py.make_goldens: random official-layout discriminator, seed {dcfg['seed']}"})
    tensors, meta = mf.with_discriminator(tensors, meta, d_t, d_meta)
    return d.double(), tensors, meta


def discriminate_case(d64, meta, seed: int) -> dict:
    """The discriminator golden tensors (float64 torch): input (B = 8), the full trace of the B = 8 call (our
    names), logits, and logits_first{4,3,1} (the first n samples scored in their own call)."""
    lv = meta["levels"][-1]
    x = np.random.RandomState(seed).randn(DISC_BATCH, 4, lv["entities"], lv["frames"]).astype(np.float32)
    x = torch.from_numpy(x).double()  # the stored float32 values, exactly
    trace = {}
    with torch.no_grad():
        logits = d64(x, trace=trace)
        out = dict(trace)
        out["input"], out["logits"] = x, logits
        for n in DISC_SUBSETS:
            out[f"logits_first{n}"] = d64(x[:n])
    return out


def _is_disc_layer_tensor(name: str) -> bool:
    return ".keep." in name


def write_discriminator_case(dcfg: dict, out_dir: str) -> dict:
    """Write model_{tag}_discriminator.safetensors (generator + discriminator, version 3) and
    discriminate_{tag}.safetensors (+ discriminate_{tag}_layers.safetensors with the `down.{l}.keep.{k}.output`
    entries when dcfg['layers']). Returns a summary: our gathered discriminator's error vs the reference (float64
    on the float64 conversion, and float64 on the float32 file), sizes."""
    d64, tensors, meta = build_discriminator_case(dcfg)
    gold = discriminate_case(d64, meta, dcfg["seed"] + 2)
    tag = dcfg["tag"]
    model_p = os.path.join(out_dir, f"model_{tag}_discriminator.safetensors")
    dis_p = os.path.join(out_dir, f"discriminate_{tag}.safetensors")
    lay_p = os.path.join(out_dir, f"discriminate_{tag}_layers.safetensors") if dcfg["layers"] else None
    mf.write_model(model_p, tensors, meta)
    arrays = {k: np.ascontiguousarray(v.numpy().astype(np.float32)) for k, v in gold.items()}
    desc = (f"MoDi discriminator golden for {os.path.basename(model_p)}, B={DISC_BATCH}, official-layout "
            "discriminator in float64 stored as float32; see tests/golden/README.md")
    md = {"golden": json.dumps({"description": desc, "model": os.path.basename(model_p), "batch": DISC_BATCH,
                                "input_seed": dcfg["seed"] + 2,
                                "stddev_group": meta["discriminator"]["stddev_group"],
                                "subsets": {f"logits_first{n}": n for n in DISC_SUBSETS},
                                "layers_file": os.path.basename(lay_p) if lay_p else None}, sort_keys=True)}
    if lay_p:
        _save_atomic(dis_p, {k: v for k, v in arrays.items() if not _is_disc_layer_tensor(k)}, md)
        _save_atomic(lay_p, {k: v for k, v in arrays.items() if _is_disc_layer_tensor(k)}, md)
    else:
        _save_atomic(dis_p, arrays, md)
    errs = {}
    _, t64, m64 = build_discriminator_case(dcfg, dtype=np.float64)
    x = gold["input"]
    with torch.no_grad():
        for label, (t, m) in (("float64 conversion", (t64, m64)), ("float32 file", (tensors, meta))):
            tr = {}
            ours = mf.discriminate_gathered(t, m, x, trace=tr, dtype=torch.float64)
            e = max((ours - gold["logits"]).abs().max().item(),
                    max((tr[k] - gold[k]).abs().max().item() for k in tr))
            for n in DISC_SUBSETS:
                e = max(e, (mf.discriminate_gathered(t, m, x[:n], dtype=torch.float64)
                            - gold[f"logits_first{n}"]).abs().max().item())
            errs[label] = e
    sizes = {p: os.path.getsize(p) for p in (model_p, dis_p, lay_p) if p}
    for p, sz in sizes.items():
        if sz >= MAX_BYTES:
            raise RuntimeError(f"{p} is {sz} bytes, over the 1 MiB golden limit")
    return {"model": model_p, "discriminate": dis_p, "layers": lay_p, "gathered_vs_reference_err": errs,
            "sizes": sizes, "n_tensors": len(arrays)}


def build_nets_case(cfg: dict, time_padding: str | None = None):
    """A random trainer generator (`nets.Generator`) for `cfg`: returns (G64, tensors (our format, float32 NumPy),
    meta). G is built with torch seed cfg['seed'] (randn weights and constant, as the trainer initialises them),
    then its zero/one-initialised biases get random values from torch seed cfg['seed'] + 1 (modulation biases
    1 + N(0, 0.3²), conv and to-motion biases N(0, 0.3²), mapping biases N(0, 0.3²) after the lr multiplier);
    normalisation from NumPy seed cfg['seed'] + 2 (as `build_case`). time_padding: cfg['time_padding'] unless
    given. G64 is the float64 generator of the FILE: built from (tensors, meta) by `Generator.from_model` and its
    parameters reloaded in float64 (so its effective weights equal the stored float32 values to float64 rounding)."""
    tp = time_padding or cfg.get("time_padding", "zeros")
    feet_idx = sorted(cfg["names"].index(f) for f in cfg["feet"])
    levels = H.build_hierarchy(cfg["parents"], feet_idx)
    torch.manual_seed(cfg["seed"])
    G = nets.Generator(levels, cfg["channels"], FRAMES, cfg["latent"], 8, time_padding=tp)
    g = torch.Generator().manual_seed(cfg["seed"] + 1)
    with torch.no_grad():
        for name, p in G.named_parameters():
            if name.endswith("mod_bias"):
                p.copy_(1 + 0.3 * torch.randn(p.shape, generator=g))
            elif name.endswith("bias"):
                p.copy_(0.3 * torch.randn(p.shape, generator=g) / (G.lr_mlp if name.startswith("mapping") else 1))
    J = levels[-1].entities
    rs = np.random.RandomState(cfg["seed"] + 2)
    mean, std = rs.randn(J, 4) * 0.5, rs.rand(J, 4) + 0.1
    offsets = cfg["offsets"] if cfg["offsets"] is not None else _bandai_offsets(cfg["parents"])
    tensors = {k: v.numpy() for k, v in G.export_tensors().items()}
    meta = G.make_meta(name=f"golden-{cfg['tag']}", joint_names=cfg["names"], parents=cfg["parents"],
                       offsets=offsets, offset_unit="cm", fps=30.0, foot_joints=cfg["feet"], mean=mean, std=std,
                       provenance={"source": "modi_py.make_goldens: random modi_py.nets.Generator (the trainer's "
                                             f"generator), time_padding {tp}",
                                   "training_data": "none (random weights)", "licence": "MIT OR Apache-2.0",
                                   "iterations": 0, "notes": f"seed {cfg['seed']}"})
    probs = mf.check_model(tensors, meta)
    if probs:
        raise RuntimeError("nets golden model: " + "; ".join(probs))
    G64 = nets.Generator.from_model(tensors, meta, levels).double()
    G64.load_export_tensors(tensors)  # again in float64: (stored / scale) * scale == stored to float64 rounding
    G64.eval()
    return G64, tensors, meta


def nets_synthesis_trace(G, wp) -> tuple:
    """`G.synthesis(wp)` (nets.Generator, W+ (B, n_latent, D)) with its per-layer tensors in the forward goldens'
    names and layouts: returns (output (B, 4, J, T), trace, sub-motions coarse -> fine). nets keeps features
    entity-major (B, J, C, T); the trace is transposed to (B, C, J, T). trace: `{layer}.style`, `{layer}.input`,
    `{layer}.pre_demod` (keep/up: `layer.conv` of the modulated input, for up convs after the transposed conv and
    the blur), `{layer}.output`, `skip_in.{l}`. The output is checked to equal `G.synthesis(wp)` exactly."""
    B = wp.shape[0]
    x = G.const.transpose(0, 1).unsqueeze(0).expand(B, -1, -1, -1)  # (B, J0, C0, T0), as G.synthesis
    skip = None
    trace, subs = {}, []
    for name, row in G.layer_rows:
        layer = G.layers[nets._k(name)]
        w = wp[:, row]
        st = layer.style(w)
        trace[f"{name}.style"] = st
        trace[f"{name}.input"] = x.transpose(1, 2)
        if name.startswith("to_motion"):
            if skip is not None:
                trace[f"skip_in.{name.split('.')[1]}"] = skip.transpose(1, 2)
            skip = layer(x, w, skip)
            trace[f"{name}.output"] = skip.transpose(1, 2)
            subs.append(skip.transpose(1, 2))
        else:
            trace[f"{name}.pre_demod"] = layer.conv(x * st[:, None, :, None]).transpose(1, 2)
            x = layer(x, w)
            trace[f"{name}.output"] = x.transpose(1, 2)
    out = skip.transpose(1, 2)
    if not torch.equal(out, G.synthesis(wp)):
        raise RuntimeError("nets_synthesis_trace does not reproduce Generator.synthesis")
    return out, trace, subs


def nets_forward_case(G64, meta) -> dict:
    """The forward golden tensors (float64 torch, names of `forward_case`) computed with a nets.Generator in
    float64. The synthesis inputs `wplus` and `rows.wplus` are rounded to float32 first (the stored values, so the
    golden outputs are the exact float64 forward of the stored W+); truncation and mixing run from the float64 w."""
    D = meta["latent_dim"]
    f32 = lambda a: a.float().double()  # noqa: E731
    z = torch.from_numpy(rng.z_for_seeds(Z_SEED, BATCH, D)).double()
    z2 = torch.from_numpy(rng.z_for_seeds(Z2_SEED, BATCH, D)).double()
    zm = torch.from_numpy(rng.z_for_seeds(MEAN_SEED, MEAN_COUNT, D)).double()
    n = int(meta["n_latent"])
    out = {"z": z}
    with torch.no_grad():
        w = G64.map(z)
        wplus = f32(w.unsqueeze(1).repeat(1, n, 1))
        motion, trace, _ = nets_synthesis_trace(G64, wplus)
        out.update(w=w, wplus=wplus, output=motion)
        out.update(trace)
        mean_latent = G64.map(zm).mean(0)  # (D)
        wt = mean_latent + PSI * (w - mean_latent)
        out.update({"trunc.psi": torch.tensor([PSI], dtype=torch.float64), "trunc.mean_latent": mean_latent,
                    "trunc.output": G64.synthesis(wt.unsqueeze(1).repeat(1, n, 1))})
        out.update({"mix.z2": z2, "mix.inject_index": torch.tensor([float(INJECT)], dtype=torch.float64),
                    "mix.output": G64.synthesis(G64.wplus([z, z2], inject_index=INJECT))})
        zr = torch.from_numpy(rng.z_for_seeds(ROWS_SEED, BATCH * n, D)).double()
        wp = f32(G64.map(zr).reshape(BATCH, n, D))
        r_out, _, subs = nets_synthesis_trace(G64, wp)
        out.update({"rows.wplus": wp, "rows.output": r_out})
        out.update({f"rows.sub.{l}": m for l, m in enumerate(subs)})
    return {k: v.detach() for k, v in out.items()}  # (conv1.input is a view of the constant parameter)


def write_nets_case(cfg: dict, out_dir: str) -> dict:
    """Write model_{tag}.safetensors (a random nets.Generator with cfg['time_padding'], `build_nets_case`) and
    forward_{tag}.safetensors + forward_{tag}_layers.safetensors (the names and split of `write_case`, values from
    `nets_forward_case`). Returns a summary: our gathered forward (float64 on the float32 file) vs the nets
    float64 values before and after their float32 storage, the same G with zero padding vs the golden output
    (which must differ), sizes."""
    G64, tensors, meta = build_nets_case(cfg)
    gold = nets_forward_case(G64, meta)
    model_p, fwd_p, lay_p, arrays = _write_forward_files(
        out_dir, cfg["tag"], tensors, meta, gold, "modi_py.nets.Generator in float64 stored as float32",
        desc_model_suffix=f" (time_padding {mf.time_padding(meta)})",
        extra={"time_padding": mf.time_padding(meta), "oracle": "modi_py.nets.Generator float64"})
    errs = {}
    with torch.no_grad():
        tr = {}
        ours, _ = mf.forward_gathered(tensors, meta, torch.from_numpy(arrays["wplus"]), trace=tr,
                                      dtype=torch.float64)
        ours_rows, _ = mf.forward_gathered(tensors, meta, torch.from_numpy(arrays["rows.wplus"]),
                                           dtype=torch.float64)
        scale = max(gold["output"].abs().max().item(), gold["rows.output"].abs().max().item())
        errs["float64 values"] = max((ours - gold["output"]).abs().max().item(),
                                     (ours_rows - gold["rows.output"]).abs().max().item(),
                                     max((tr[k] - gold[k]).abs().max().item() for k in tr)) / scale
        errs["float32 golden"] = max(float(np.abs(ours.numpy() - arrays["output"]).max()),
                                     float(np.abs(ours_rows.numpy() - arrays["rows.output"]).max())) / scale
        zeros_meta = {k: v for k, v in meta.items() if k != "time_padding"}
        zeros_meta["version"] = mf.content_version(zeros_meta)
        zero_out, _ = mf.forward_gathered(tensors, zeros_meta, torch.from_numpy(arrays["wplus"]),
                                          dtype=torch.float64)
        errs["zero padding vs golden"] = (zero_out - gold["output"]).abs().max().item() / scale
    sizes = {p: os.path.getsize(p) for p in (model_p, fwd_p, lay_p)}
    for p, sz in sizes.items():
        if sz >= MAX_BYTES:
            raise RuntimeError(f"{p} is {sz} bytes, over the 1 MiB golden limit")
    return {"model": model_p, "forward": fwd_p, "layers": lay_p, "gathered_vs_nets_rel": errs, "sizes": sizes,
            "n_tensors": len(arrays)}


def main(argv=None) -> int:
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=os.path.join(here, "..", "..", "tests", "golden"))
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    out = os.path.abspath(a.out)
    os.makedirs(out, exist_ok=True)
    for p in H.write_hierarchy_goldens(out):
        print("wrote", p)
    p = os.path.join(out, "rng.json")
    write_json(p, rng.rng_golden(), indent=1)
    print("wrote", p)
    for cfg in (SMALL, BANDAI_TINY):
        s = write_case(cfg, out)
        for k in ("model", "forward", "layers"):
            print(f"wrote {s[k]} ({s['sizes'][s[k]]} bytes)")
        print(f"  {s['n_tensors']} golden tensors; our gathered forward (float64 on the float32 file) vs the "
              f"official-layout reference: max abs err {s['gathered_vs_reference_err']:.2e}")
    for ecfg in (ENC_BANDAI_TINY, ENC_SMALL):
        s = write_encoder_case(ecfg, out)
        for k in ("model", "encode"):
            print(f"wrote {s[k]} ({s['sizes'][s[k]]} bytes)")
        errs = ", ".join(f"{k} {v:.2e}" for k, v in s["gathered_vs_reference_err"].items())
        print(f"  {s['n_tensors']} golden tensors; our gathered encoder (float64 on the float32 file) vs the "
              f"official-layout reference: max abs err {errs}")
    for dcfg in (DISC_BANDAI_TINY, DISC_SMALL):
        s = write_discriminator_case(dcfg, out)
        for k in ("model", "discriminate", "layers"):
            if s[k]:
                print(f"wrote {s[k]} ({s['sizes'][s[k]]} bytes)")
        errs = ", ".join(f"{k} {v:.2e}" for k, v in s["gathered_vs_reference_err"].items())
        print(f"  {s['n_tensors']} golden tensors; our gathered discriminator (float64) vs the official-layout "
              f"reference (float64), logits and trace: max abs err {errs}")
    s = write_nets_case(BANDAI_TINY_REPLICATE, out)
    for k in ("model", "forward", "layers"):
        print(f"wrote {s[k]} ({s['sizes'][s[k]]} bytes)")
    errs = ", ".join(f"{k} {v:.2e}" for k, v in s["gathered_vs_nets_rel"].items())
    print(f"  {s['n_tensors']} golden tensors; our gathered forward (float64 on the float32 file) vs nets.Generator "
          f"(float64), max abs err relative to max |output|: {errs}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
