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
  a model plus an encoder section; `encoder_tensor_shapes(meta)`, `encoder_edges(...)`.
- `check_model` also validates an encoder section (names, shapes, nothing extra, n_latent == the generator's,
  finite values; a version-1 file cannot have one).
- `parse_mask(spec)` / `frame_keep(spec, T)`: the frame masks `none | prefix:K | inbetween:K` (spec §11).
- `encode_gathered(tensors, meta, x, mask=None, trace=None, dtype=None)`: normalised motion (B, 4, J, T) ->
  W+ (B, n_latent, latent_dim), written directly from §6 on the gathered weights (the oracle for the encoder).

Discriminator (optional, version 3, MODEL_FORMAT.md §7):
- `make_discriminator_meta(...)`: the `"discriminator"` metadata object; `with_discriminator(tensors, meta,
  d_tensors, d_meta)`: a model plus a discriminator section (version 3); `discriminator_tensor_shapes(meta)`.
- `check_model` validates it like the encoder's (metadata keys and types, names, shapes, nothing missing or extra,
  finite values; a version-1 or version-2 file cannot have one).
- `discriminate_gathered(tensors, meta, x, trace=None, dtype=None)`: normalised motion (B, 4, J, T) -> realism
  logits (B, 1), written directly from §7 on the gathered weights: the encoder's conv trunk (shared code,
  `_d_trunk`) run down to level 0, the minibatch-stddev channel (`minibatch_stddev`), the final conv and the two
  linears.

Time padding (version 4, MODEL_FORMAT.md): the optional top-level key `"time_padding"` says how the GENERATOR's
keep convs (U = 3), up convs and to-motion skip upsampling pad the time axis: `"zeros"` (the official code; the
default when the key is absent) or `"replicate"` (x[-1] := x[0], x[T] := x[T-1]; the issue-9 ablation,
`nets.Generator(time_padding="replicate")`). Writers omit the key for zeros (so every zero-padded file stays
byte-identical) and write `"time_padding": "replicate"` otherwise; the encoder and discriminator always pad with
zeros. `time_padding(meta)` reads it; `forward_gathered` implements both.

Versions: readers accept 1, 2, 3 and 4. Writers emit the lowest version that holds the content (`content_version`):
a generator-only file is version 1 (so generator files stay byte-identical to those written before the encoder
existed and readable by version-1 readers), a file with an encoder is version 2 (`with_encoder`), a file with a
discriminator (with or without an encoder) version 3 (`with_discriminator`; `with_encoder` keeps 3), and any file
whose metadata has the key `time_padding` (writers: only for replicate) version 4. A file of version < 4 with the
key is refused by `check_model`, as is any value other than "zeros" / "replicate".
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
    "encode_gathered", "MASK_KINDS", "content_version", "make_discriminator_meta", "with_discriminator",
    "discriminator_tensor_shapes", "discriminator_levels", "discriminate_gathered", "minibatch_stddev",
    "TIME_PADDINGS", "TIME_PADDING_VERSION", "time_padding",
]

FORMAT = "modi-model"
VERSION = 4  # the newest version (2 adds the optional encoder section, 3 the optional discriminator section,
#              4 the optional generator time padding "time_padding")
VERSIONS = (1, 2, 3, 4)  # every version the readers accept
GENERATOR_VERSION = 1  # what a generator-only, zero-padded file is written as (see the module doc)
TIME_PADDINGS = ("zeros", "replicate")  # the values of the metadata key "time_padding" ("zeros" when absent)
TIME_PADDING_VERSION = 4  # the first version that may have the key "time_padding"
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
              latent_dim: int = 512, mapping_layers: int = 8, up_axis: str = "y",
              time_padding: str = "zeros") -> dict:
    """Assemble the metadata object of MODEL_FORMAT.md §1.

    joint_names, parents: the finest skeletal entities (one per joint, 0 = root).
    offsets: (J_skel, 3) joint offsets relative to the parent, in `offset_unit` ("cm" or "m").
    foot_joints: names of the foot joints (their indices become the foot entities; ascending index order).
    channels, frames: per level, coarse -> fine (e.g. [256,128,64,64,32], [4,8,16,32,64]).
    mean, std: normalisation of the finest level, entity-major (J, 4): raw = normalised * std + mean.
    provenance: free-form dict (source, training_data, licence, iterations, notes).
    time_padding: the generator's padding in time, "zeros" (official: the key is omitted and the version is 1, the
    metadata is exactly that of a file written before the key existed) or "replicate" (the key
    `"time_padding": "replicate"` and version 4).
    """
    if time_padding not in TIME_PADDINGS:
        raise ModelFormatError(f"time_padding: expected one of {list(TIME_PADDINGS)}, found {time_padding!r}")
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
    meta = {
        "format": FORMAT, "version": GENERATOR_VERSION, "name": str(name),
        "latent_dim": int(latent_dim), "mapping_layers": int(mapping_layers),
        "n_latent": n_latent_for_levels(len(levels)),
    }
    if time_padding != "zeros":  # writers omit the key for the default zero padding
        meta["time_padding"] = str(time_padding)
        meta["version"] = content_version(meta)
    meta.update({
        "levels": levels_to_json(levels, channels, frames),
        "skeleton": {
            "joint_names": names, "parents": [int(p) for p in parents],
            "offsets": [[float(v) for v in row] for row in off], "offset_unit": offset_unit,
            "up_axis": up_axis, "fps": float(fps),
            "foot_joints": [names[i] for i in feet],
        },
        "normalisation": {"mean": mean.tolist(), "std": std.tolist()},
        "provenance": dict(provenance),
    })
    return meta


def time_padding(meta: dict) -> str:
    """The generator's padding in time of a metadata object: its `"time_padding"` ("zeros" when the key is absent).
    Raises ModelFormatError for any other value than "zeros" / "replicate"."""
    tp = meta.get("time_padding", "zeros")
    if not (isinstance(tp, str) and tp in TIME_PADDINGS):
        raise ModelFormatError(f"metadata.time_padding: expected one of {list(TIME_PADDINGS)}, found {tp!r}")
    return tp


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
    """Expected tensor name -> shape for the metadata (including the `encoder.*` / `discriminator.*` tensors when it
    has those sections)."""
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
    if meta.get("discriminator") is not None:
        out.update(discriminator_tensor_shapes(meta))
    return out


def check_model(tensors: dict, meta: dict) -> list:
    """All problems of a model (empty list when valid): metadata keys, hierarchy, frames, tensor names/shapes, and the
    optional encoder (§6) and discriminator (§7) sections (their metadata, names, shapes, finite values)."""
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
    has_disc = meta.get("discriminator") is not None
    if has_disc and meta["version"] in (1, 2):
        probs.append(f"metadata.discriminator: a version-{meta['version']} file cannot have a discriminator "
                     "section (write version 3)")
    if "time_padding" in meta:
        tp = meta["time_padding"]
        if not (isinstance(tp, str) and tp in TIME_PADDINGS):
            probs.append(f"metadata.time_padding: expected one of {list(TIME_PADDINGS)}, found {tp!r}")
        if meta["version"] in VERSIONS and meta["version"] < TIME_PADDING_VERSION:
            probs.append(f"metadata.time_padding: a version-{meta['version']} file cannot have the key "
                         f"'time_padding' (found {tp!r}; write version {TIME_PADDING_VERSION}, or omit the key for "
                         "the default zero padding)")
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
    if has_disc:
        probs += _check_discriminator_meta(meta)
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
        if k.startswith(("encoder.", "discriminator.")) and k in tensors and tuple(tensors[k].shape) == shapes[k]:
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


def _pad_edges(x, p: int, mode: str):
    """x (.., T) -> (.., T + 2p) with p frames added at each end of the time axis: zeros, or (mode "replicate")
    copies of the first / last frame (x[-k] := x[0], x[T-1+k] := x[T-1], k = 1..p)."""
    import torch
    import torch.nn.functional as F
    if mode == "zeros":
        return F.pad(x, (p, p))
    if mode != "replicate":
        raise ValueError(f"time padding: expected one of {list(TIME_PADDINGS)}, found {mode!r}")
    first, last = x[..., :1], x[..., -1:]
    return torch.cat([first.expand(*x.shape[:-1], p), x, last.expand(*x.shape[:-1], p)], -1)


def _blur_valid(z):
    """y[n] = .25 zi[n] + .75 zi[n+1] + .75 zi[n+2] + .25 zi[n+3], zi (.., N) -> y (.., N-3), no padding (the up
    conv's blur when z already holds the transposed conv's values one step beyond each end)."""
    n = z.shape[-1] - 3
    return .25 * z[..., 0:n] + .75 * z[..., 1:n + 1] + .75 * z[..., 2:n + 2] + .25 * z[..., 3:n + 3]


def _upsample_time(x, mode: str = "zeros"):
    """u[2t] = .25 x[t-1] + .75 x[t], u[2t+1] = .75 x[t] + .25 x[t+1], (.., T) -> (.., 2T); outside [0, T) x is 0
    (mode "zeros") or the edge frame (mode "replicate": x[-1] := x[0], x[T] := x[T-1])."""
    import torch
    xp = _pad_edges(x, 1, mode)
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

    The metadata's `time_padding` (`time_padding(meta)`) sets the padding of the modulated input x of every conv
    on its time axis: x[-1] = x[T] = 0 ("zeros") or x[-1] := x[0], x[T] := x[T-1] ("replicate"):
    - keep conv (U = 3; conv1 on the constant too): y[t] = sum_u W[u] x[t+u-1];
    - up conv (U = 3, stride 2): z[k] = sum over t in [-1, T] and u with 2t + u = k of W[u] x[t], for k in
      [-1, 2T+1] ("zeros": only t in [0, T), and z = 0 outside [0, 2T]); y[n] = .25 z[n-1] + .75 z[n]
      + .75 z[n+1] + .25 z[n+2], n in [0, 2T);
    - to-motion skip upsampling: u[2t] = .25 s[t-1] + .75 s[t], u[2t+1] = .75 s[t] + .25 s[t+1] with the same
      padding of s. The to-motion convs themselves are U = 1 (no padding).
    """
    import torch
    pad_mode = time_padding(meta)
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
        if s.kind == "up" and pad_mode == "replicate":
            if s.U != 3:
                raise ModelFormatError(f"layer {s.name}: an up conv has U = 3, found {s.U}")
            # xr[..., i] = x[i-1] for i in [0, T+1] (replicated edges); z[..., k+1] = z[k] for k in [-1, 2T+1]:
            # u = 0 puts x[t] at k = 2t (t in [0, T]), u = 1 at k = 2t+1 (t in [-1, T]), u = 2 at k = 2t+2
            # (t in [-1, T-1]); the contributions beyond [-1, 2T+1] (k = -2, 2T+2) are not needed by the blur
            xr = _pad_edges(xg, 1, "replicate")  # (B, C, E, T+2)
            z = x.new_zeros(B, e.shape[0], O, 2 * Tin + 3)
            z[..., 1:2 * Tin + 2:2] += torch.einsum("eoc,bcet->beot", W[:, 0], xr[..., 1:Tin + 2])
            z[..., 0:2 * Tin + 3:2] += torch.einsum("eoc,bcet->beot", W[:, 1], xr[..., 0:Tin + 2])
            z[..., 1:2 * Tin + 2:2] += torch.einsum("eoc,bcet->beot", W[:, 2], xr[..., 0:Tin + 1])
            y = x.new_zeros(B, J_out, O, 2 * Tin + 3).index_add_(1, e[:, 0], z)
            return _blur_valid(y.transpose(1, 2))  # (B, O, J, 2T)
        if s.kind == "up":
            z = x.new_zeros(B, e.shape[0], O, 2 * Tin + 1)
            for u in range(s.U):
                z[..., u:u + 2 * Tin:2] += torch.einsum("eoc,bcet->beot", W[:, u], xg)
            y = x.new_zeros(B, J_out, O, 2 * Tin + 1).index_add_(1, e[:, 0], z)
            return _blur_after_transposed(y.transpose(1, 2))
        p = s.U // 2
        xp = _pad_edges(xg, p, pad_mode) if p else xg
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
                y = y + torch.einsum("fc,boct->boft", M, _upsample_time(skip, pad_mode))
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
    inbetween:K keeps 0..K-1 and T-K..T-1, none keeps all; 1 = kept, 0 = set to 0 (the dataset mean).
    The Rust engine's rule (`FrameMask`): prefix:K needs K <= T, inbetween:K needs 2K <= T; anything else (a mask
    that masks nothing, or more than the motion) is refused here too."""
    kind, k = parse_mask(spec)
    if kind == "mixed":
        raise ValueError("frame_keep: 'mixed' is a random per-sample mask (training only)")
    if (kind == "prefix" and k > T) or (kind == "inbetween" and 2 * k > T):
        need = "1 <= K <= frames" if kind == "prefix" else "1 <= 2K <= frames"
        raise ValueError(f"frame mask {spec!r} does not fit a {T}-frame motion ({kind}:K needs {need})")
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


def content_version(meta: dict) -> int:
    """The lowest version that holds the file's content: 4 when the metadata has the key `time_padding` (writers
    write it only for "replicate"), else 3 with a discriminator section, else 2 with an encoder section, else 1 (the
    version writers emit, MODEL_FORMAT.md)."""
    if "time_padding" in meta:
        return TIME_PADDING_VERSION
    if meta.get("discriminator") is not None:
        return 3
    if meta.get("encoder") is not None:
        return 2
    return GENERATOR_VERSION


def with_encoder(tensors: dict, meta: dict, enc_tensors: dict, enc_meta: dict) -> tuple:
    """A model (tensors, meta) plus an encoder section: returns (tensors, meta) of a version-2 file, or version 3
    when the model has a discriminator section, or 4 when its metadata has `time_padding` (`content_version`; the
    other tensors and metadata unchanged, any previous `encoder.*` tensors replaced). Raises ModelFormatError
    listing every problem of the result."""
    t = {k: v for k, v in tensors.items() if not k.startswith("encoder.")}
    t.update(enc_tensors)
    m = json.loads(json.dumps(meta))
    m["encoder"] = json.loads(json.dumps(enc_meta))
    m["version"] = content_version(m)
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


def _gathered_d_conv(tensors: dict, meta: dict, name: str, kind: str, level: int, h, dtype):
    """One gathered conv of the D trunk (§6, §7) before its bias: `{name}.weight` (E, U, O, C) applied to h
    (B, C, J[level], T) on the edges `encoder_edges(meta, kind, level)`.

    kind 'from_motion' (U = 1) / 'keep' (U = 3, zero padding): same level, (B, O, J[level], T);
    'down' (U = 3): blur pad (2, 2) then stride 2, (B, O, J[level-1], T/2); 'skip' (U = 1): blur pad (1, 1) then
    stride 2, (B, O, J[level-1], T/2)."""
    import torch
    dev = h.device
    e = torch.tensor(encoder_edges(meta, kind, level), dtype=torch.long, device=dev).reshape(-1, 2)
    W = _t(tensors, f"{name}.weight", dtype, dev)  # (E, U, O, C)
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
    y = h.new_zeros(h.shape[0], n_out, O, Tout).index_add_(1, e[:, 0], acc)
    return y.transpose(1, 2)


def _gathered_d_act(tensors: dict, name: str, y, dtype):
    """Bias + lrelu_0.2 · √2 of a D conv output y (B, O, J, T) with `{name}.bias` (O)."""
    return _lrelu(y + _t(tensors, f"{name}.bias", dtype, y.device)[None, :, None, None])


def _d_trunk(tensors: dict, meta: dict, x, prefix: str, keep_convs: int, stop_level: int, put, dtype):
    """The conv trunk shared by the encoder (§6) and the discriminator (§7), on the gathered `{prefix}.*` weights:
    from_motion conv at level L-1, then for l = L-1 .. stop_level+1 a residual block l -> l-1 (`keep_convs` keep
    convs, the downsampling conv and the skip, (main + skip)/√2). x (B, 4, J[L-1], T[L-1]) -> h (B, C[S], J[S],
    T[S]). put(name, value) receives `from_motion.output`, `down.{l}.keep.{k}.output`, `down.{l}.conv.output`,
    `down.{l}.skip.output` and `down.{l}.output`."""
    L = len(meta["levels"])
    name = f"{prefix}.from_motion"
    h = _gathered_d_act(tensors, name, _gathered_d_conv(tensors, meta, name, "from_motion", L - 1, x, dtype), dtype)
    put("from_motion.output", h)
    for l in range(L - 1, int(stop_level), -1):
        m = h
        for k in range(int(keep_convs)):
            name = f"{prefix}.down.{l}.keep.{k}"
            m = _gathered_d_act(tensors, name, _gathered_d_conv(tensors, meta, name, "keep", l, m, dtype), dtype)
            put(f"down.{l}.keep.{k}.output", m)
        name = f"{prefix}.down.{l}.conv"
        m = _gathered_d_act(tensors, name, _gathered_d_conv(tensors, meta, name, "down", l, m, dtype), dtype)
        sk = _gathered_d_conv(tensors, meta, f"{prefix}.down.{l}.skip", "skip", l, h, dtype)
        h = (m + sk) / math.sqrt(2.0)
        put(f"down.{l}.conv.output", m)
        put(f"down.{l}.skip.output", sk)
        put(f"down.{l}.output", h)
    return h


def _d_input(x, meta: dict, who: str):
    """x as a torch tensor checked to be (B, 4, J[L-1], T[L-1]); returns (x, J, T)."""
    import torch
    x = torch.as_tensor(x)
    lv = meta["levels"][-1]
    J, T = lv["entities"], lv["frames"]
    if x.ndim != 4 or tuple(x.shape[1:]) != (N_CHANNELS, J, T):
        raise ValueError(f"{who}: x must be (B, 4, {J}, {T}), found {tuple(x.shape)}")
    return x, J, T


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
    x, J, T = _d_input(x, meta, "encode_gathered")
    dtype = dtype or (x.dtype if x.dtype.is_floating_point else torch.float32)
    x = x.to(dtype)
    dev = x.device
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

    put("input", x)
    h = _d_trunk(tensors, meta, x, "encoder", int(enc["keep_convs"]), int(enc["stop_level"]), put, dtype)
    flat = h.reshape(B, -1)
    put("flat", flat)
    p = _lrelu(flat @ Tn("encoder.predictor.0.weight").T + Tn("encoder.predictor.0.bias"))
    put("predictor.0.output", p)
    wp = (p @ Tn("encoder.predictor.1.weight").T + Tn("encoder.predictor.1.bias")).reshape(
        B, int(enc["n_latent"]), int(meta["latent_dim"]))
    put("wplus", wp)
    return wp


# ---------------------------------------------------------------------------------------------------------------
# Discriminator section (MODEL_FORMAT.md §7)
# ---------------------------------------------------------------------------------------------------------------

def make_discriminator_meta(*, channels: list, keep_convs: int = 2, stddev_group: int = 4,
                            training: Optional[dict] = None) -> dict:
    """The metadata `"discriminator"` object of §7. channels: per level coarse -> fine (official D: the
    generator's); keep_convs per residual block (official 2); stddev_group: the minibatch-stddev group size G
    (official 4). training: informational {iterations, notes, ...}."""
    tr = {"iterations": 0, "notes": ""}
    tr.update(training or {})
    return {"channels": [int(c) for c in channels], "keep_convs": int(keep_convs),
            "stddev_group": int(stddev_group), "training": tr}


def with_discriminator(tensors: dict, meta: dict, d_tensors: dict, d_meta: dict) -> tuple:
    """A model (tensors, meta; generator, with or without an encoder) plus a discriminator section: returns
    (tensors, meta) of a version-3 file, or version 4 when its metadata has `time_padding` (`content_version`; the
    other tensors and metadata unchanged, any previous `discriminator.*` tensors replaced). Raises
    ModelFormatError listing every problem of the result."""
    t = {k: v for k, v in tensors.items() if not k.startswith("discriminator.")}
    t.update(d_tensors)
    m = json.loads(json.dumps(meta))
    m["discriminator"] = json.loads(json.dumps(d_meta))
    m["version"] = content_version(m)
    probs = check_model(t, m)
    if probs:
        raise ModelFormatError("model with discriminator: " + "; ".join(probs))
    return t, m


def discriminator_levels(meta: dict) -> list:
    """The residual-block levels of the discriminator, in execution order: L-1, L-2, ..., 1 (each block goes from
    level l to l-1; the trunk ends at level 0)."""
    return list(range(len(meta["levels"]) - 1, 0, -1))


def discriminator_tensor_shapes(meta: dict) -> dict:
    """Expected `discriminator.*` tensor name -> shape for a metadata object with a discriminator section (§7)."""
    d = meta["discriminator"]
    C = [int(c) for c in d["channels"]]
    L = len(meta["levels"])
    J = [int(lv["entities"]) for lv in meta["levels"]]
    T = [int(lv["frames"]) for lv in meta["levels"]]
    K = int(d["keep_convs"])
    out = {"discriminator.from_motion.weight": (J[L - 1], 1, C[L - 1], N_CHANNELS),
           "discriminator.from_motion.bias": (C[L - 1],)}
    for l in discriminator_levels(meta):
        for k in range(K):
            out[f"discriminator.down.{l}.keep.{k}.weight"] = (len(encoder_edges(meta, "keep", l)), 3, C[l], C[l])
            out[f"discriminator.down.{l}.keep.{k}.bias"] = (C[l],)
        out[f"discriminator.down.{l}.conv.weight"] = (len(encoder_edges(meta, "down", l)), 3, C[l - 1], C[l])
        out[f"discriminator.down.{l}.conv.bias"] = (C[l - 1],)
        out[f"discriminator.down.{l}.skip.weight"] = (J[l - 1], 1, C[l - 1], C[l])
    out["discriminator.final_conv.weight"] = (len(encoder_edges(meta, "keep", 0)), 3, C[0], C[0] + 1)
    out["discriminator.final_conv.bias"] = (C[0],)
    out["discriminator.final_linear.0.weight"] = (C[0], C[0] * J[0] * T[0])
    out["discriminator.final_linear.0.bias"] = (C[0],)
    out["discriminator.final_linear.1.weight"] = (1, C[0])
    out["discriminator.final_linear.1.bias"] = (1,)
    return out


def _check_discriminator_meta(meta: dict) -> list:
    """Problems of the metadata `"discriminator"` object (the generator part already checked)."""
    d = meta["discriminator"]
    if not isinstance(d, dict):
        return [f"metadata.discriminator: expected an object or null, found {type(d).__name__}"]
    probs = [f"metadata.discriminator: missing key '{k}'" for k in ("channels", "keep_convs", "stddev_group")
             if k not in d]
    if probs:
        return probs
    L = len(meta["levels"])
    ch = d["channels"]
    if not (isinstance(ch, list) and len(ch) == L and all(_is_int(c) and c >= 1 for c in ch)):
        probs.append(f"metadata.discriminator.channels: expected {L} integers >= 1 (one per level), found {ch!r}")
    if not (_is_int(d["keep_convs"]) and d["keep_convs"] >= 0):
        probs.append(f"metadata.discriminator.keep_convs: expected an integer >= 0, found {d['keep_convs']!r}")
    if not (_is_int(d["stddev_group"]) and d["stddev_group"] >= 1):
        probs.append(f"metadata.discriminator.stddev_group: expected an integer >= 1, found {d['stddev_group']!r}")
    tr = d.get("training")
    if tr is not None and not isinstance(tr, dict):
        probs.append(f"metadata.discriminator.training: expected an object, found {type(tr).__name__}")
    return probs


def minibatch_stddev(h, stddev_group: int):
    """The minibatch-stddev step of §7: h (B, C, J, T) -> (B, C+1, J, T), h with one more channel (index C) equal
    to s_{b mod M} everywhere, where G = min(B, stddev_group), M = B/G and, for m = 0..M-1, s_m = mean over
    (c, j, t) of sqrt(var_g(h[g·M + m, c, j, t]) + 1e-8) (biased variance over the G samples g = 0..G-1).
    Raises ValueError when B is not a multiple of G."""
    import torch
    B = h.shape[0]
    G = min(B, int(stddev_group))
    if B < 1 or G < 1 or B % G:
        raise ValueError(f"minibatch stddev: batch {B} is not a multiple of the group G = min(B, stddev_group "
                         f"{stddev_group}) = {G} (the official D's view fails)")
    M = B // G
    hv = h.reshape(G, M, -1)  # hv[g, m] = h[g·M + m] flattened in (C, J, T) order
    var = ((hv - hv.mean(0, keepdim=True)) ** 2).mean(0)  # (M, C·J·T)
    s_m = torch.sqrt(var + 1e-8).mean(1)  # (M,)
    s_b = s_m[torch.arange(B, device=h.device) % M]  # (B,)
    return torch.cat([h, s_b[:, None, None, None].expand(B, 1, h.shape[2], h.shape[3])], 1)


def discriminate_gathered(tensors: dict, meta: dict, x, trace: Optional[dict] = None, dtype=None):
    """Discriminator forward on our format (MODEL_FORMAT.md §7): normalised motion x (B, 4, J_L, T_L) -> realism
    logits (B, 1), computed edge by edge on the gathered (E, U, O, C) weights.

    The logits of a call depend on all its motions through the minibatch-stddev channel: G = min(B, stddev_group),
    B must be a multiple of G (ValueError otherwise), and sample b is grouped with the samples b' = b mod (B/G)
    (mod B/G). dtype defaults to x's dtype (float64 for references). trace: optional dict filled with `input`,
    `from_motion.output`, `down.{l}.keep.{k}.output`, `down.{l}.conv.output`, `down.{l}.skip.output`,
    `down.{l}.output` (l = L-1 .. 1; all (B, C, J, T) at their level), `stddev.output` (B, C0+1, J0, T0: the final
    conv's input, h plus the stddev channel), `final_conv.output` (B, C0, J0, T0), `flat` (B, C0·J0·T0),
    `final_linear.0.output` (B, C0) and `logits` (B, 1).
    """
    import torch
    if meta.get("discriminator") is None:
        raise ValueError("discriminate_gathered: the model has no discriminator section")
    d = meta["discriminator"]
    x, _, _ = _d_input(x, meta, "discriminate_gathered")
    dtype = dtype or (x.dtype if x.dtype.is_floating_point else torch.float32)
    x = x.to(dtype)
    dev = x.device
    B = x.shape[0]
    G = min(B, int(d["stddev_group"]))
    if B < 1 or B % G:
        raise ValueError(f"discriminate_gathered: batch {B} is not a multiple of the minibatch-stddev group "
                         f"G = min(B, stddev_group {d['stddev_group']}) = {G} (the official D's view fails)")
    Tn = lambda n: _t(tensors, n, dtype, dev)  # noqa: E731

    def put(name, v):
        if trace is not None:
            trace[name] = v

    put("input", x)
    h = _d_trunk(tensors, meta, x, "discriminator", int(d["keep_convs"]), 0, put, dtype)  # (B, C0, J0, T0)
    st = minibatch_stddev(h, int(d["stddev_group"]))
    put("stddev.output", st)
    f = _gathered_d_act(tensors, "discriminator.final_conv",
                        _gathered_d_conv(tensors, meta, "discriminator.final_conv", "keep", 0, st, dtype), dtype)
    put("final_conv.output", f)
    flat = f.reshape(B, -1)
    put("flat", flat)
    p = _lrelu(flat @ Tn("discriminator.final_linear.0.weight").T + Tn("discriminator.final_linear.0.bias"))
    put("final_linear.0.output", p)
    logits = p @ Tn("discriminator.final_linear.1.weight").T + Tn("discriminator.final_linear.1.bias")
    put("logits", logits)
    return logits
