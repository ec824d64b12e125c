"""Our `modi-model` file format (docs/MODEL_FORMAT.md): read/write, layer table, edge lists, and a torch forward.

File: one `.safetensors` with float32 tensors and `__metadata__["modi"] = json.dumps(meta)`.

- `write_model(path, tensors, meta)` / `read_model(path) -> (tensors, meta)`: atomic write (temp file + rename).
- `make_meta(...)`: the metadata object from a skeleton, channels/frames, normalisation and provenance.
- `layer_specs(meta)`: the fixed layer sequence of §2 (`LayerSpec`: name, kind keep/up/to_motion, level, C, O, U,
  W+ row); `edges(meta, layer)`: the (out entity, in entity) edge list of §3.
- `check_model(tensors, meta) -> list[str]`: every problem of a file (metadata, hierarchy, names, shapes) at once.
- `mapping(tensors, meta, z)`: z (B, 512) -> w (B, 512); `make_wplus(...)`: truncation and style mixing to W+
  (B, n_latent, 512); `forward_gathered(tensors, meta, wplus)`: W+ -> output (B, 4, J, T) (normalised space) and the
  per-level sub-motions, implemented directly on the gathered edge weights (float32 or float64).

Encoder (optional, version 2, MODEL_FORMAT.md §6):
- `make_encoder_meta(...)`: the `"encoder"` metadata object; `with_encoder(tensors, meta, enc_tensors, enc_meta)`:
  a generator model plus an encoder section (version 2); `encoder_tensor_shapes(meta)`, `encoder_edges(...)`.
- `check_model` also validates an encoder section (names, shapes, nothing extra, n_latent == the generator's,
  finite values; a version-1 file cannot have one).
- `parse_mask(spec)` / `frame_keep(spec, T)`: the frame masks `none | prefix:K | inbetween:K` (spec §11).
- `encode_gathered(tensors, meta, x, mask=None, trace=None, dtype=None)`: normalised motion (B, 4, J, T) ->
  W+ (B, n_latent, latent_dim), written directly from §6 on the gathered weights (the oracle for the encoder).

Versions: readers accept 1 and 2. Writers emit the lowest version that holds the content: a generator-only file is
version 1 (so generator files stay byte-identical to those written before the encoder existed and readable by
version-1 readers), a file with an encoder is version 2 (`with_encoder`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .atomic import atomic_path
from .hierarchy import build_hierarchy, levels_to_json

__all__ = [
    "FORMAT", "VERSION", "LayerSpec", "write_model", "read_model", "make_meta", "layer_specs", "layer_spec",
    "edges", "n_latent_for_levels", "tensor_shapes", "check_model", "unpool_matrix_np", "mapping", "make_wplus",
    "mean_latent", "forward_gathered", "ModelFormatError", "VERSIONS", "GENERATOR_VERSION", "make_encoder_meta",
    "with_encoder", "encoder_tensor_shapes", "encoder_edges", "encoder_levels", "parse_mask", "frame_keep",
    "encode_gathered", "MASK_KINDS",
]

FORMAT = "modi-model"
VERSION = 2  # the newest version (adds the optional encoder section)
VERSIONS = (1, 2)  # every version the readers accept
GENERATOR_VERSION = 1  # what a generator-only file is written as (see the module doc)
MASK_KINDS = ("none", "prefix", "inbetween", "mixed")
N_CHANNELS = 4  # quaternion (w, x, y, z) per entity
LR_MUL = 0.01  # mapping-network EqualLinear lr multiplier


class ModelFormatError(ValueError):
    """A model file or metadata object that breaks docs/MODEL_FORMAT.md; the message lists every problem."""


# ---------------------------------------------------------------------------------------------------------------
# File I/O
# ---------------------------------------------------------------------------------------------------------------

def write_model(path: str, tensors: dict, meta: dict) -> None:
    """Write `tensors` (name -> float32 array, C order) and `meta` (JSON object) to `path` atomically.

    The file is written to a temporary file in the same directory and renamed over `path`, so a failure never
    leaves a half-written model.
    """
    from safetensors.numpy import save_file

    arrays = {}
    for name, t in tensors.items():
        a = t.detach().cpu().numpy() if hasattr(t, "detach") else np.asarray(t)
        if a.dtype != np.float32:
            raise ModelFormatError(f"{path}: tensor '{name}' must be float32, found {a.dtype}")
        arrays[name] = np.ascontiguousarray(a)
    text = json.dumps(meta, allow_nan=False)
    with atomic_path(path) as tmp:
        save_file(arrays, tmp, metadata={"modi": text})


def read_model(path: str) -> tuple:
    """Read a model file: returns (tensors: dict name -> np.float32 array, meta: dict)."""
    from safetensors import safe_open

    try:
        with safe_open(path, framework="numpy") as f:
            md = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except FileNotFoundError:
        raise
    except Exception as e:  # safetensors raises its own error types for corrupt headers
        raise ModelFormatError(f"{path}: not a readable safetensors file ({e})") from e
    if "modi" not in md:
        raise ModelFormatError(f"{path}: safetensors __metadata__ has no key 'modi' (found keys {sorted(md)})")
    try:
        meta = json.loads(md["modi"])
    except json.JSONDecodeError as e:
        raise ModelFormatError(f"{path}: __metadata__['modi'] is not valid JSON ({e})") from e
    for k, a in tensors.items():
        if a.dtype != np.float32:
            raise ModelFormatError(f"{path}: tensor '{k}' must be float32, found {a.dtype}")
    return tensors, meta


# ---------------------------------------------------------------------------------------------------------------
# Metadata
# ---------------------------------------------------------------------------------------------------------------

def n_latent_for_levels(n_levels: int) -> int:
    """W+ rows: 3 * (levels - 1) + 2 (14 for 5 levels)."""
    return 3 * (n_levels - 1) + 2


def make_meta(*, name: str, joint_names: list, parents: list, offsets, offset_unit: str, fps: float,
              foot_joints: list, channels: list, frames: list, mean, std, provenance: dict,
              latent_dim: int = 512, mapping_layers: int = 8, up_axis: str = "y") -> dict:
    """Assemble the metadata object of MODEL_FORMAT.md §1.

    joint_names, parents: the finest skeletal entities (one per joint, 0 = root).
    offsets: (J_skel, 3) joint offsets relative to the parent, in `offset_unit` ("cm" or "m").
    foot_joints: names of the foot joints (their indices become the foot entities; ascending index order).
    channels, frames: per level, coarse -> fine (e.g. [256,128,64,64,32], [4,8,16,32,64]).
    mean, std: normalisation of the finest level, entity-major (J, 4): raw = normalised * std + mean.
    provenance: free-form dict (source, training_data, licence, iterations, notes).
    """
    names = [str(n) for n in joint_names]
    if len(names) != len(parents):
        raise ModelFormatError(f"joint_names has {len(names)} entries, parents {len(parents)}")
    missing = [n for n in foot_joints if n not in names]
    if missing:
        raise ModelFormatError(f"foot joints {missing} are not in joint_names")
    feet = sorted(names.index(n) for n in foot_joints)
    levels = build_hierarchy(list(parents), feet)
    if len(channels) != len(levels) or len(frames) != len(levels):
        raise ModelFormatError(f"the skeleton gives {len(levels)} levels; channels has {len(channels)} entries, "
                               f"frames {len(frames)}")
    off = np.asarray(offsets, dtype=np.float64)
    if off.shape != (len(names), 3):
        raise ModelFormatError(f"offsets must have shape ({len(names)}, 3), found {off.shape}")
    J = levels[-1].entities
    mean = np.asarray(mean, dtype=np.float64)
    std = np.asarray(std, dtype=np.float64)
    if mean.shape != (J, N_CHANNELS) or std.shape != (J, N_CHANNELS):
        raise ModelFormatError(f"mean/std must be entity-major ({J}, 4), found {mean.shape} / {std.shape}")
    return {
        "format": FORMAT, "version": GENERATOR_VERSION, "name": str(name),
        "latent_dim": int(latent_dim), "mapping_layers": int(mapping_layers),
        "n_latent": n_latent_for_levels(len(levels)),
        "levels": levels_to_json(levels, channels, frames),
        "skeleton": {
            "joint_names": names, "parents": [int(p) for p in parents],
            "offsets": [[float(v) for v in row] for row in off], "offset_unit": offset_unit,
            "up_axis": up_axis, "fps": float(fps),
            "foot_joints": [names[i] for i in feet],
        },
        "normalisation": {"mean": mean.tolist(), "std": std.tolist()},
        "provenance": dict(provenance),
    }


@dataclass(frozen=True)
class LayerSpec:
    """One generator layer (MODEL_FORMAT.md §2).

    kind: "keep" (U=3, same level), "up" (U=3, level-1 -> level), "to_motion" (U=1, C -> 4).
    level: the level of the layer's output. in_channels C, out_channels O, U the temporal kernel width,
    row the W+ row that styles it.
    """

    name: str
    kind: str
    level: int
    in_channels: int
    out_channels: int
    U: int
    row: int


def layer_specs(meta: dict) -> list:
    """The fixed layer sequence for the metadata's levels, in execution order."""
    ch = [int(lv["channels"]) for lv in meta["levels"]]
    L = len(ch)
    specs = [LayerSpec("conv1", "keep", 0, ch[0], ch[0], 3, 0),
             LayerSpec("to_motion.0", "to_motion", 0, ch[0], N_CHANNELS, 1, 1)]
    for l in range(1, L):
        n = 3 * (l - 1)
        specs += [LayerSpec(f"convs.{n}", "up", l, ch[l - 1], ch[l], 3, 3 * l - 2),
                  LayerSpec(f"convs.{n + 1}", "keep", l, ch[l], ch[l], 3, 3 * l - 2),
                  LayerSpec(f"convs.{n + 2}", "keep", l, ch[l], ch[l], 3, 3 * l - 1),
                  LayerSpec(f"to_motion.{l}", "to_motion", l, ch[l], N_CHANNELS, 1, 3 * l + 1)]
    return specs


def layer_spec(meta: dict, layer) -> LayerSpec:
    """The LayerSpec of a layer given by name (or a LayerSpec, returned as is)."""
    if isinstance(layer, LayerSpec):
        return layer
    for s in layer_specs(meta):
        if s.name == layer:
            return s
    raise KeyError(f"no layer named '{layer}' for {len(meta['levels'])} levels")


def edges(meta: dict, layer) -> list:
    """Edge list [(out_entity, in_entity), ...] of a layer (MODEL_FORMAT.md §3), in weight-row order.

    keep: for output j, inputs levels[l].neighbours[j]; to_motion: (j, j); up into level l: for fine f, the coarse
    c (ascending) with f in levels[l].pool[c] (a fine entity without a coarse parent has no edge).
    """
    s = layer_spec(meta, layer)
    lv = meta["levels"][s.level]
    if s.kind == "keep":
        return [(j, i) for j, nb in enumerate(lv["neighbours"]) for i in nb]
    if s.kind == "to_motion":
        return [(j, j) for j in range(lv["entities"])]
    pool = lv["pool"]
    return [(f, c) for f in range(lv["entities"]) for c in range(len(pool)) if f in pool[c]]


def unpool_matrix_np(meta: dict, level: int) -> np.ndarray:
    """Skip unpool matrix M (J_level, J_level-1), float64: M[f, c] = 1/|{c : f in pool[c]}| for f in pool[c]."""
    lv = meta["levels"][level]
    jc = meta["levels"][level - 1]["entities"]
    m = np.zeros((lv["entities"], jc))
    for c, group in enumerate(lv["pool"]):
        for f in group:
            m[f, c] = 1.0
    s = m.sum(1, keepdims=True)
    return np.divide(m, s, out=np.zeros_like(m), where=s > 0)


def tensor_shapes(meta: dict) -> dict:
    """Expected tensor name -> shape for the metadata (including the `encoder.*` tensors when it has an encoder)."""
    D = int(meta["latent_dim"])
    out = {}
    for k in range(int(meta["mapping_layers"])):
        out[f"mapping.{k}.weight"] = (D, D)
        out[f"mapping.{k}.bias"] = (D,)
    lv0 = meta["levels"][0]
    out["const"] = (int(lv0["channels"]), int(lv0["entities"]), int(lv0["frames"]))
    for s in layer_specs(meta):
        out[f"{s.name}.modulation.weight"] = (s.in_channels, D)
        out[f"{s.name}.modulation.bias"] = (s.in_channels,)
        out[f"{s.name}.weight"] = (len(edges(meta, s)), s.U, s.out_channels, s.in_channels)
        out[f"{s.name}.bias"] = (s.out_channels,)
    if meta.get("encoder") is not None:
        out.update(encoder_tensor_shapes(meta))
    return out


def check_model(tensors: dict, meta: dict) -> list:
    """All problems of a model (empty list when valid): metadata keys, hierarchy, frames, tensor names/shapes."""
    probs = []
    for k in ("format", "version", "latent_dim", "mapping_layers", "n_latent", "levels", "skeleton",
              "normalisation"):
        if k not in meta:
            probs.append(f"metadata: missing key '{k}'")
    if probs:
        return probs
    if meta["format"] != FORMAT:
        probs.append(f"metadata.format: expected '{FORMAT}', found {meta['format']!r}")
    if meta["version"] not in VERSIONS:
        probs.append(f"metadata.version: expected one of {list(VERSIONS)}, found {meta['version']!r}")
    has_encoder = meta.get("encoder") is not None
    if has_encoder and meta["version"] == 1:
        probs.append("metadata.encoder: a version-1 file cannot have an encoder section (write version 2)")
    sk = meta["skeleton"]
    try:
        names = sk["joint_names"]
        feet = sorted(names.index(n) for n in sk["foot_joints"])
        ref = levels_to_json(build_hierarchy(sk["parents"], feet))
    except (KeyError, ValueError) as e:
        probs.append(f"metadata.skeleton: {e}")
        return probs
    if len(meta["levels"]) != len(ref):
        probs.append(f"metadata.levels: expected {len(ref)} levels for the skeleton, found {len(meta['levels'])}")
        return probs
    for i, (got, exp) in enumerate(zip(meta["levels"], ref)):
        for key, val in exp.items():
            if got.get(key) != val:
                probs.append(f"metadata.levels[{i}].{key}: expected {val}, found {got.get(key)}")
    fr = [lv.get("frames") for lv in meta["levels"]]
    for i in range(1, len(fr)):
        if fr[i] != 2 * fr[i - 1]:
            probs.append(f"metadata.levels[{i}].frames: expected {2 * fr[i - 1]} (twice level {i - 1}), found {fr[i]}")
    if meta["n_latent"] != n_latent_for_levels(len(ref)):
        probs.append(f"metadata.n_latent: expected {n_latent_for_levels(len(ref))}, found {meta['n_latent']}")
    J = ref[-1]["entities"]
    for key in ("mean", "std"):
        a = np.asarray(meta["normalisation"].get(key), dtype=np.float64)
        if a.shape != (J, N_CHANNELS):
            probs.append(f"metadata.normalisation.{key}: expected shape ({J}, 4), found {a.shape}")
    if len(sk.get("offsets", [])) != len(names):
        probs.append(f"metadata.skeleton.offsets: expected {len(names)} rows, found {len(sk.get('offsets', []))}")
    if probs:
        return probs
    if has_encoder:
        probs += _check_encoder_meta(meta)
        if probs:
            return probs
    shapes = tensor_shapes(meta)
    for k, shp in shapes.items():
        if k not in tensors:
            probs.append(f"tensor '{k}': missing (expected shape {shp})")
        elif tuple(tensors[k].shape) != shp:
            probs.append(f"tensor '{k}': expected shape {shp}, found {tuple(tensors[k].shape)}")
    for k in tensors:
        if k not in shapes:
            probs.append(f"tensor '{k}': unexpected name")
    for k in shapes:
        if k.startswith("encoder.") and k in tensors and tuple(tensors[k].shape) == shapes[k]:
            if not np.all(np.isfinite(np.asarray(tensors[k]))):
                probs.append(f"tensor '{k}': contains NaN or infinity")
    return probs


# ---------------------------------------------------------------------------------------------------------------
# Torch forward on our format
# ---------------------------------------------------------------------------------------------------------------

def _t(tensors: dict, name: str, dtype, device=None):
    import torch
    return torch.as_tensor(np.asarray(tensors[name]) if not hasattr(tensors[name], "detach") else tensors[name],
                           device=device).to(dtype)


def _lrelu(x):
    import torch.nn.functional as F
    return F.leaky_relu(x, 0.2) * math.sqrt(2.0)


def mapping(tensors: dict, meta: dict, z, dtype=None):
    """Mapping network: z (B, latent_dim) -> w (B, latent_dim). PixelNorm over the last axis, then 8 EqualLinear
    layers (pre-scaled weights) with fused lrelu(0.2)·√2. dtype defaults to z's dtype (float32 for NumPy input)."""
    import torch
    z = torch.as_tensor(z)
    dtype = dtype or (z.dtype if z.dtype.is_floating_point else torch.float32)
    x = z.to(dtype)
    x = x * torch.rsqrt(torch.mean(x * x, dim=-1, keepdim=True) + 1e-8)
    for k in range(int(meta["mapping_layers"])):
        W = _t(tensors, f"mapping.{k}.weight", dtype, x.device)
        b = _t(tensors, f"mapping.{k}.bias", dtype, x.device)
        x = _lrelu(x @ W.T + b)
    return x


def mean_latent(tensors: dict, meta: dict, z):
    """Truncation centre w̄ = mean over rows of mapping(z), z (N, latent_dim) -> (latent_dim,)."""
    return mapping(tensors, meta, z).mean(0)


def make_wplus(w1, w2=None, inject_index: Optional[int] = None, psi: float = 1.0, mean_latent=None,
               n_latent: int = 14):
    """Build W+ (B, n_latent, D) like the official `Generator.forward` with input_is_latent=True.

    w1: (B, D) or (B, n_latent, D); w2: optional second style (B, D) for mixing: rows [0, inject_index) take w1,
    rows [inject_index, n_latent) take w2 (inject_index in [1, n_latent-1], required with w2).
    Truncation (psi != 1, needs mean_latent (D,)) is applied to each style first: w' = w̄ + psi (w - w̄).
    """
    import torch
    styles = [torch.as_tensor(w1)] + ([torch.as_tensor(w2)] if w2 is not None else [])
    if psi != 1.0:
        if mean_latent is None:
            raise ValueError("truncation psi != 1 needs mean_latent")
        m = torch.as_tensor(mean_latent).to(styles[0].dtype)
        styles = [m + psi * (s - m) for s in styles]
    if len(styles) == 1:
        s = styles[0]
        if s.ndim == 3:
            if s.shape[1] != n_latent:
                raise ValueError(f"W+ must have {n_latent} rows, found {s.shape[1]}")
            return s
        return s.unsqueeze(1).repeat(1, n_latent, 1)
    if inject_index is None or not (1 <= inject_index <= n_latent - 1):
        raise ValueError(f"style mixing needs inject_index in [1, {n_latent - 1}], found {inject_index}")
    a = styles[0].unsqueeze(1).repeat(1, inject_index, 1)
    b = styles[1].unsqueeze(1).repeat(1, n_latent - inject_index, 1)
    return torch.cat([a, b], 1)


def _blur_after_transposed(z):
    """y[n] = .25 z[n-1] + .75 z[n] + .75 z[n+1] + .25 z[n+2], z (.., 2T+1) -> y (.., 2T), z = 0 outside."""
    import torch.nn.functional as F
    zp = F.pad(z, (1, 1))
    n = z.shape[-1] - 1
    return .25 * zp[..., 0:n] + .75 * zp[..., 1:n + 1] + .75 * zp[..., 2:n + 2] + .25 * zp[..., 3:n + 3]


def _upsample_time(x):
    """u[2t] = .25 x[t-1] + .75 x[t], u[2t+1] = .75 x[t] + .25 x[t+1] (x = 0 outside), (.., T) -> (.., 2T)."""
    import torch
    import torch.nn.functional as F
    xp = F.pad(x, (1, 1))
    T = x.shape[-1]
    even = .25 * xp[..., 0:T] + .75 * xp[..., 1:T + 1]
    odd = .75 * xp[..., 1:T + 1] + .25 * xp[..., 2:T + 2]
    return torch.stack([even, odd], -1).flatten(-2)


def forward_gathered(tensors: dict, meta: dict, wplus, trace: Optional[dict] = None, dtype=None):
    """Generator forward on our format (MODEL_FORMAT.md §4).

    wplus: (B, n_latent, D). Returns (output (B, 4, J, T) normalised, sub_motions: list of the to_motion outputs per
    level, coarse -> fine). dtype defaults to wplus's dtype (use float64 for references).
    trace: optional dict filled with `{layer}.style` (B, C), `{layer}.input` (B, C, J, T), `{layer}.pre_demod`
    (B, O, J, T; keep/up convs, before demod), `{layer}.output` (B, O, J, T) and `skip_in.{l}` (l >= 1).
    """
    import torch
    wplus = torch.as_tensor(wplus)
    dtype = dtype or (wplus.dtype if wplus.dtype.is_floating_point else torch.float32)
    wplus = wplus.to(dtype)
    dev = wplus.device
    B = wplus.shape[0]
    if wplus.ndim != 3 or wplus.shape[1] != int(meta["n_latent"]):
        raise ValueError(f"wplus must be (B, {meta['n_latent']}, {meta['latent_dim']}), found {tuple(wplus.shape)}")
    T = lambda n: _t(tensors, n, dtype, dev)  # noqa: E731

    def style(s):
        return wplus[:, s.row] @ T(f"{s.name}.modulation.weight").T + T(f"{s.name}.modulation.bias")

    def conv(s, x, st):
        e = torch.tensor(edges(meta, s), dtype=torch.long, device=dev).reshape(-1, 2)
        W = T(f"{s.name}.weight")  # (E, U, O, C)
        xs = x * st[:, :, None, None]
        lv = meta["levels"][s.level]
        J_out, O = lv["entities"], s.out_channels
        xg = xs[:, :, e[:, 1], :]  # (B, C, E, Tin)
        Tin = x.shape[-1]
        if s.kind == "up":
            z = x.new_zeros(B, e.shape[0], O, 2 * Tin + 1)
            for u in range(s.U):
                z[..., u:u + 2 * Tin:2] += torch.einsum("eoc,bcet->beot", W[:, u], xg)
            y = x.new_zeros(B, J_out, O, 2 * Tin + 1).index_add_(1, e[:, 0], z)
            return _blur_after_transposed(y.transpose(1, 2))
        p = s.U // 2
        xp = torch.nn.functional.pad(xg, (p, p))
        acc = 0
        for u in range(s.U):
            acc = acc + torch.einsum("eoc,bcet->beot", W[:, u], xp[..., u:u + Tin])
        y = x.new_zeros(B, J_out, O, Tin).index_add_(1, e[:, 0], acc)
        return y.transpose(1, 2)

    x = T("const").unsqueeze(0).repeat(B, 1, 1, 1)
    skip = None
    subs = []
    for s in layer_specs(meta):
        st = style(s)
        if trace is not None:
            trace[f"{s.name}.style"] = st
            trace[f"{s.name}.input"] = x
        y = conv(s, x, st)
        if s.kind == "to_motion":
            y = y + T(f"{s.name}.bias")[None, :, None, None]
            if s.level > 0:
                if trace is not None:
                    trace[f"skip_in.{s.level}"] = skip
                M = torch.as_tensor(unpool_matrix_np(meta, s.level), dtype=dtype, device=dev)
                y = y + torch.einsum("fc,boct->boft", M, _upsample_time(skip))
            skip = y
            subs.append(y)
            if trace is not None:
                trace[f"{s.name}.output"] = y
            continue  # x (the features) is unchanged by to_motion
        if trace is not None:
            trace[f"{s.name}.pre_demod"] = y
        y = y / y.std(dim=(2, 3), keepdim=True)
        x = _lrelu(y + T(f"{s.name}.bias")[None, :, None, None])
        if trace is not None:
            trace[f"{s.name}.output"] = x
    return skip, subs


# ---------------------------------------------------------------------------------------------------------------
# Encoder section (MODEL_FORMAT.md §6)
# ---------------------------------------------------------------------------------------------------------------

def parse_mask(spec) -> tuple:
    """A frame-mask spec -> (kind, K): None / "none" -> ("none", 0); "prefix:K" / "inbetween:K" -> (kind, K) with
    K >= 1; "mixed" -> ("mixed", 0) (a training option: a random mask per sample, see `train_encoder`)."""
    if spec is None:
        return "none", 0
    s = str(spec).strip()
    if s in ("none", "mixed"):
        return s, 0
    kind, sep, k = s.partition(":")
    if kind in ("prefix", "inbetween") and sep and k.isdigit() and int(k) >= 1:
        return kind, int(k)
    raise ValueError(f"frame mask {spec!r}: expected none, prefix:K, inbetween:K or mixed (K an integer >= 1)")


def frame_keep(spec, T: int) -> np.ndarray:
    """Per-frame keep factors (T,) float64 of a mask spec (spec §11): prefix:K keeps frames 0..K-1,
    inbetween:K keeps 0..K-1 and T-K..T-1, none keeps all; 1 = kept, 0 = set to 0 (the dataset mean)."""
    kind, k = parse_mask(spec)
    if kind == "mixed":
        raise ValueError("frame_keep: 'mixed' is a random per-sample mask (training only)")
    keep = np.ones(T)
    if kind == "prefix":
        keep[k:] = 0
    elif kind == "inbetween":
        keep[:] = 0
        keep[:min(k, T)] = 1
        keep[max(T - k, 0):] = 1
    return keep


def make_encoder_meta(*, channels: list, stop_level: int, keep_convs: int, hidden: int, n_latent: int,
                      training: Optional[dict] = None) -> dict:
    """The metadata `"encoder"` object of §6. channels: per level coarse -> fine; stop_level S (official
    latent_rec_idx = L - S); keep_convs per residual block (official 1); hidden: the predictor's first width;
    n_latent: W+ rows (== the generator's). training: informational {iterations, mask, data, notes, ...}."""
    tr = {"iterations": 0, "mask": "none", "notes": ""}
    tr.update(training or {})
    parse_mask(tr["mask"])
    return {"channels": [int(c) for c in channels], "stop_level": int(stop_level), "keep_convs": int(keep_convs),
            "hidden": int(hidden), "n_latent": int(n_latent), "training": tr}


def with_encoder(tensors: dict, meta: dict, enc_tensors: dict, enc_meta: dict) -> tuple:
    """A generator model (tensors, meta) plus an encoder section: returns (tensors, meta) of a version-2 file (the
    generator's tensors and metadata unchanged, any previous `encoder.*` tensors replaced). Raises ModelFormatError
    listing every problem of the result."""
    t = {k: v for k, v in tensors.items() if not k.startswith("encoder.")}
    t.update(enc_tensors)
    m = json.loads(json.dumps(meta))
    m["version"] = 2
    m["encoder"] = json.loads(json.dumps(enc_meta))
    probs = check_model(t, m)
    if probs:
        raise ModelFormatError("model with encoder: " + "; ".join(probs))
    return t, m


def encoder_levels(meta: dict) -> list:
    """The residual-block levels of the encoder, in execution order: L-1, L-2, ..., stop_level+1 (each block goes
    from level l to l-1)."""
    L = len(meta["levels"])
    return list(range(L - 1, int(meta["encoder"]["stop_level"]), -1))


def encoder_edges(meta: dict, kind: str, level: int) -> list:
    """Edges [(out entity, in entity), ...] of an encoder conv, in weight-row order (§6):
    'from_motion' (j, j) at `level`; 'keep' (j, i) for i in levels[level].neighbours[j]; 'down' (c, f) for coarse
    c ascending and f in levels[level].pool[c] in list order; 'skip' (c, last entry of levels[level].pool[c])."""
    lv = meta["levels"][level]
    if kind == "from_motion":
        return [(j, j) for j in range(lv["entities"])]
    if kind == "keep":
        return [(j, i) for j, nb in enumerate(lv["neighbours"]) for i in nb]
    if kind == "down":
        return [(c, f) for c, g in enumerate(lv["pool"]) for f in g]
    if kind == "skip":
        return [(c, g[-1]) for c, g in enumerate(lv["pool"])]
    raise ValueError(f"unknown encoder conv kind {kind!r}")


def encoder_tensor_shapes(meta: dict) -> dict:
    """Expected `encoder.*` tensor name -> shape for a metadata object with an encoder section (§6)."""
    enc = meta["encoder"]
    C = [int(c) for c in enc["channels"]]
    L = len(meta["levels"])
    J = [int(lv["entities"]) for lv in meta["levels"]]
    T = [int(lv["frames"]) for lv in meta["levels"]]
    S, K, H = int(enc["stop_level"]), int(enc["keep_convs"]), int(enc["hidden"])
    D, nl = int(meta["latent_dim"]), int(enc["n_latent"])
    out = {"encoder.from_motion.weight": (J[L - 1], 1, C[L - 1], N_CHANNELS),
           "encoder.from_motion.bias": (C[L - 1],)}
    for l in encoder_levels(meta):
        for k in range(K):
            out[f"encoder.down.{l}.keep.{k}.weight"] = (len(encoder_edges(meta, "keep", l)), 3, C[l], C[l])
            out[f"encoder.down.{l}.keep.{k}.bias"] = (C[l],)
        out[f"encoder.down.{l}.conv.weight"] = (len(encoder_edges(meta, "down", l)), 3, C[l - 1], C[l])
        out[f"encoder.down.{l}.conv.bias"] = (C[l - 1],)
        out[f"encoder.down.{l}.skip.weight"] = (J[l - 1], 1, C[l - 1], C[l])
    out["encoder.predictor.0.weight"] = (H, C[S] * J[S] * T[S])
    out["encoder.predictor.0.bias"] = (H,)
    out["encoder.predictor.1.weight"] = (nl * D, H)
    out["encoder.predictor.1.bias"] = (nl * D,)
    return out


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _check_encoder_meta(meta: dict) -> list:
    """Problems of the metadata `"encoder"` object (the generator part already checked)."""
    enc = meta["encoder"]
    if not isinstance(enc, dict):
        return [f"metadata.encoder: expected an object or null, found {type(enc).__name__}"]
    probs = []
    L = len(meta["levels"])
    for k in ("channels", "stop_level", "keep_convs", "hidden", "n_latent"):
        if k not in enc:
            probs.append(f"metadata.encoder: missing key '{k}'")
    if probs:
        return probs
    ch = enc["channels"]
    if not (isinstance(ch, list) and len(ch) == L and all(_is_int(c) and c >= 1 for c in ch)):
        probs.append(f"metadata.encoder.channels: expected {L} integers >= 1 (one per level), found {ch!r}")
    if not (_is_int(enc["stop_level"]) and 0 <= enc["stop_level"] <= L - 1):
        probs.append(f"metadata.encoder.stop_level: expected an integer in [0, {L - 1}], found {enc['stop_level']!r}")
    if not (_is_int(enc["keep_convs"]) and enc["keep_convs"] >= 0):
        probs.append(f"metadata.encoder.keep_convs: expected an integer >= 0, found {enc['keep_convs']!r}")
    if not (_is_int(enc["hidden"]) and enc["hidden"] >= 1):
        probs.append(f"metadata.encoder.hidden: expected an integer >= 1, found {enc['hidden']!r}")
    if enc["n_latent"] != meta["n_latent"]:
        probs.append(f"metadata.encoder.n_latent: expected {meta['n_latent']} (the generator's n_latent), "
                     f"found {enc['n_latent']!r}")
    tr = enc.get("training")
    if tr is not None:
        if not isinstance(tr, dict):
            probs.append(f"metadata.encoder.training: expected an object, found {type(tr).__name__}")
        elif "mask" in tr:
            try:
                parse_mask(tr["mask"])
            except ValueError as e:
                probs.append(f"metadata.encoder.training.mask: {e}")
    return probs


def _blur_down(z, pad: int):
    """D blur [1,3,3,1]/8 along time with zero padding (pad, pad): pad 2 -> b[n] = (z[n-2] + 3 z[n-1] + 3 z[n] +
    z[n+1]) / 8, n = 0..T (length T+1); pad 1 -> b[n] = (z[n-1] + 3 z[n] + 3 z[n+1] + z[n+2]) / 8, n = 0..T-2."""
    import torch.nn.functional as F
    zp = F.pad(z, (pad, pad))
    n = zp.shape[-1] - 3
    return (zp[..., 0:n] + 3 * zp[..., 1:n + 1] + 3 * zp[..., 2:n + 2] + zp[..., 3:n + 3]) / 8


def encode_gathered(tensors: dict, meta: dict, x, mask=None, trace: Optional[dict] = None, dtype=None):
    """Encoder forward on our format (MODEL_FORMAT.md §6): normalised motion x (B, 4, J_L, T_L) -> W+
    (B, n_latent, latent_dim), computed edge by edge on the gathered (E, U, O, C) weights.

    mask: None / "none" / "prefix:K" / "inbetween:K" (spec §11), or per-frame keep factors (T,) or (B, T)
    multiplied into x. dtype defaults to x's dtype (float64 for references). trace: optional dict filled with
    `input` (the masked input), `from_motion.output`, `down.{l}.keep.{k}.output`, `down.{l}.conv.output` (main
    path after bias + lrelu), `down.{l}.skip.output`, `down.{l}.output` ((main + skip)/√2), all (B, C, J, T) at
    their level, `flat` (B, C·J·T), `predictor.0.output` (B, hidden) and `wplus`.
    """
    import torch
    if meta.get("encoder") is None:
        raise ValueError("encode_gathered: the model has no encoder section")
    enc = meta["encoder"]
    x = torch.as_tensor(x)
    dtype = dtype or (x.dtype if x.dtype.is_floating_point else torch.float32)
    x = x.to(dtype)
    dev = x.device
    L = len(meta["levels"])
    J, T = meta["levels"][L - 1]["entities"], meta["levels"][L - 1]["frames"]
    if x.ndim != 4 or tuple(x.shape[1:]) != (N_CHANNELS, J, T):
        raise ValueError(f"encode_gathered: x must be (B, 4, {J}, {T}), found {tuple(x.shape)}")
    B = x.shape[0]
    if mask is not None:
        if isinstance(mask, str):
            keep = torch.as_tensor(frame_keep(mask, T), dtype=dtype, device=dev)
        else:
            keep = torch.as_tensor(mask, device=dev).to(dtype)
        keep = keep.reshape(-1, 1, 1, T) if keep.ndim == 2 else keep.reshape(1, 1, 1, T)
        x = x * keep
    Tn = lambda n: _t(tensors, n, dtype, dev)  # noqa: E731

    def put(name, v):
        if trace is not None:
            trace[name] = v

    def conv(name, kind, level, h):
        """One gathered conv at `level` (input entities), returning (B, O, J_out, T_out) before bias."""
        e = torch.tensor(encoder_edges(meta, kind, level), dtype=torch.long, device=dev).reshape(-1, 2)
        W = Tn(f"{name}.weight")  # (E, U, O, C)
        E, U, O, _ = W.shape
        if kind == "down":
            hb = _blur_down(h, 2)  # (B, C, J, T+1)
            Tout = h.shape[-1] // 2
            taps = [hb[..., u:u + 2 * Tout - 1:2] for u in range(U)]
        elif kind == "skip":
            hb = _blur_down(h, 1)  # (B, C, J, T-1)
            Tout = h.shape[-1] // 2
            taps = [hb[..., 0:2 * Tout - 1:2]]
        else:
            Tout = h.shape[-1]
            p = U // 2
            hp = torch.nn.functional.pad(h, (p, p))
            taps = [hp[..., u:u + Tout] for u in range(U)]
        n_out = meta["levels"][level - 1 if kind in ("down", "skip") else level]["entities"]
        acc = 0
        for u in range(U):
            acc = acc + torch.einsum("eoc,bcet->beot", W[:, u], taps[u][:, :, e[:, 1], :])
        y = h.new_zeros(B, n_out, O, Tout).index_add_(1, e[:, 0], acc)
        return y.transpose(1, 2)

    def act(y, name):
        return _lrelu(y + Tn(f"{name}.bias")[None, :, None, None])

    put("input", x)
    h = act(conv("encoder.from_motion", "from_motion", L - 1, x), "encoder.from_motion")
    put("from_motion.output", h)
    for l in encoder_levels(meta):
        m = h
        for k in range(int(enc["keep_convs"])):
            m = act(conv(f"encoder.down.{l}.keep.{k}", "keep", l, m), f"encoder.down.{l}.keep.{k}")
            put(f"down.{l}.keep.{k}.output", m)
        m = act(conv(f"encoder.down.{l}.conv", "down", l, m), f"encoder.down.{l}.conv")
        s = conv(f"encoder.down.{l}.skip", "skip", l, h)
        h = (m + s) / math.sqrt(2.0)
        put(f"down.{l}.conv.output", m)
        put(f"down.{l}.skip.output", s)
        put(f"down.{l}.output", h)
    flat = h.reshape(B, -1)
    put("flat", flat)
    p = _lrelu(flat @ Tn("encoder.predictor.0.weight").T + Tn("encoder.predictor.0.bias"))
    put("predictor.0.output", p)
    wp = (p @ Tn("encoder.predictor.1.weight").T + Tn("encoder.predictor.1.bias")).reshape(
        B, int(enc["n_latent"]), int(meta["latent_dim"]))
    put("wplus", wp)
    return wp
