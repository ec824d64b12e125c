"""MoDi generator and discriminator computed directly in the gathered (edge-list) layout of docs/MODEL_FORMAT.md.

Math follows spec §3 (generator) and §4.1 (discriminator) exactly, but instead of dense masked 5-D weights every
skeletal conv stores one (U, O, C) kernel per (output entity, input entity) edge: raw weight (E, U, O, C). The
equalised learning rate of the official code is kept: the raw parameters are initialised N(0, 1) (EqualLinear:
N(0, 1) / lr_mul) and multiplied in the forward pass by
- convs: 1/sqrt(C * n_in(j) * U) per OUTPUT entity j (n_in = neighbour count); the up conv uses the COARSE INPUT
  entity's 1/sqrt(C * |pool(c)| * U) (the official quirk); the D down convs use the coarse output entity;
- EqualLinear: lr_mul / sqrt(in) on the weight, lr_mul on the bias (mapping lr_mul = 0.01, D linears 1);
- modulation: 1/sqrt(512) on the weight, bias initialised to 1.
`Generator.export_tensors()` bakes these scales into the MODEL_FORMAT tensors, so the exported file's forward equals
`Generator.forward` up to float rounding; `Generator.make_meta(...)` gives the file's metadata (with the G's time
padding: the key `"time_padding": "replicate"` and version 4 for the issue-9 ablation, nothing for zeros) and
`Generator.from_model(tensors, meta)` builds the G of a model file (its structure, time padding and tensors).

`Discriminator.export_tensors()` gives the `discriminator.*` tensors of MODEL_FORMAT.md §7 (its forward equals
`model_format.discriminate_gathered` on them). `Encoder` is the MoDi encoder E (spec §4.2: the D trunk with one
keep conv per residual block, run down to a stop level, then a two-layer EqualLinear predictor to W+), built from
the same EdgeConv / ConvLayer / ResBlock pieces; `Encoder.export_tensors()` gives the `encoder.*` tensors of
MODEL_FORMAT.md §6.

Shapes: motions are (B, C, J, T) (channels, entities, frames); latents z / w are (B, 512); W+ is (B, n_latent, 512).
"""
from __future__ import annotations

import math
import random

import torch
import torch.nn as nn
import torch.nn.functional as F

from .hierarchy import Level, build_hierarchy, levels_to_json, unpool_matrix

SQRT2 = math.sqrt(2.0)


def lrelu_act(x: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """FusedLeakyReLU: lrelu_0.2(x + bias[channel]) * sqrt(2); x (B, O, ...), bias (O)."""
    if bias is not None:
        x = x + bias.view(1, -1, *([1] * (x.dim() - 2)))
    return F.leaky_relu(x, 0.2) * SQRT2


def lrelu_act_c(x: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """FusedLeakyReLU on entity-major activations (B, J, O, T): lrelu_0.2(x + bias[o]) * sqrt(2)."""
    if bias is not None:
        x = x + bias.view(1, 1, -1, 1)
    return F.leaky_relu(x, 0.2) * SQRT2


def pad_time(x: torch.Tensor, p: int, mode: str) -> torch.Tensor:
    """Pad the last (time) axis by p frames on both sides: zeros, or replicating the edge frames (any rank)."""
    if mode == "zeros":
        return F.pad(x, (p, p))
    return F.pad(x.reshape(-1, 1, x.shape[-1]), (p, p), mode="replicate").reshape(*x.shape[:-1], x.shape[-1] + 2 * p)


def keep_edges(neighbours: list[list[int]]) -> tuple[list[int], list[int]]:
    """Edges of a keep conv: (out_idx, in_idx) lists, output entities in order, inputs in neighbour-list order."""
    out_idx, in_idx = [], []
    for j, nb in enumerate(neighbours):
        for i in nb:
            out_idx.append(j)
            in_idx.append(i)
    return out_idx, in_idx


def up_edges(pool: list[list[int]], n_fine: int) -> tuple[list[int], list[int]]:
    """Edges of an up conv: for fine f ascending, coarse c ascending with f in pool[c]. Returns (fine, coarse)."""
    fine, coarse = [], []
    for f in range(n_fine):
        for c, group in enumerate(pool):
            if f in group:
                fine.append(f)
                coarse.append(c)
    return fine, coarse


class EqualLinear(nn.Module):
    """EqualLinear (rosinality): y = x (W * lr_mul/sqrt(in))^T + b * lr_mul, optional fused lrelu. x (B, in)."""

    def __init__(self, d_in: int, d_out: int, lr_mul: float = 1.0, activate: bool = False, bias_init: float = 0.0):
        super().__init__()
        self.weight = nn.Parameter(torch.randn(d_out, d_in) / lr_mul)
        self.bias = nn.Parameter(torch.full((d_out,), bias_init / lr_mul) if bias_init else torch.zeros(d_out))
        self.scale = lr_mul / math.sqrt(d_in)
        self.lr_mul = lr_mul
        self.activate = activate

    def effective(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self.weight * self.scale, self.bias * self.lr_mul

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        w, b = self.effective()
        if self.activate:
            return lrelu_act(x @ w.t(), b)
        return x @ w.t() + b


class EdgeConv(nn.Module):
    """Skeletal temporal conv in gathered layout (no modulation): raw weight (E, U, O, C), scale (E,).

    Internal activations are entity-major (B, J, C, T) so that gathering the input entities of all edges gives a
    contiguous (B, E*C, T) tensor and every edge is one group of a grouped conv1d (profiled ~3x faster on CPU than
    einsum/bmm, ~2x faster than the dense masked conv).
    kind 'keep': y[b,j,o,t] = sum_{e=(j,i)} sum_u sum_c W[e,u,o,c] x[b,i,c,t+u-U//2] (zero padding, or with
                 `time_padding` "replicate" x[.., -1] := x[.., 0], x[.., T] := x[.., T-1]).
    kind 'up':   transposed stride-2 conv (length 2T+1) + [.25,.75,.75,.25] blur -> 2T, (B,Jc,C,T) -> (B,Jf,O,2T)
                 ("replicate": one replicated input frame at each end, transposed conv, crop [1:-1] (length 2T+3),
                 blur without padding).
    kind 'down': [1,3,3,1]/8 blur (pad 2,2 for U=3, 1,1 for U=1) + stride-2 valid conv, (B,Jf,C,T) -> (B,Jc,O,T/2).
    """

    #: time padding of keep / up convs: "zeros" (the official code) or "replicate" (the issue-9 ablation, set by
    #: `Generator(time_padding=...)`; the model format's `"time_padding"`, version 4)
    time_padding = "zeros"

    def __init__(self, kind: str, c_in: int, c_out: int, U: int, out_idx: list[int], in_idx: list[int],
                 n_out: int, scale: list[float]):
        super().__init__()
        self.kind, self.U, self.n_out, self.c_in, self.c_out = kind, U, n_out, c_in, c_out
        E = len(out_idx)
        self.E = E
        self.weight = nn.Parameter(torch.randn(E, U, c_out, c_in))
        self.register_buffer("out_idx", torch.tensor(out_idx, dtype=torch.long), persistent=False)
        self.register_buffer("in_idx", torch.tensor(in_idx, dtype=torch.long), persistent=False)
        self.register_buffer("scale", torch.tensor(scale, dtype=torch.float32), persistent=False)

    def effective_weight(self) -> torch.Tensor:
        """(E, U, O, C) effective weight = raw * per-edge scale."""
        return self.weight * self.scale.view(-1, 1, 1, 1)

    def _scatter(self, ye: torch.Tensor) -> torch.Tensor:
        # ye (B, E, O, T) -> (B, n_out, O, T)
        B, _, O, T = ye.shape
        return ye.new_zeros(B, self.n_out, O, T).index_add(1, self.out_idx, ye)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        W = self.effective_weight()
        U, E, C, O = self.U, self.E, self.c_in, self.c_out
        B = x.shape[0]
        xe = x.index_select(1, self.in_idx)  # (B, E, C, T)
        T = xe.shape[-1]
        if self.kind == "keep":
            w = W.permute(0, 2, 3, 1).reshape(E * O, C, U)
            if self.time_padding == "replicate" and U > 1:
                xr = pad_time(xe.reshape(B, E * C, T), U // 2, "replicate")
                ye = F.conv1d(xr, w, groups=E)
            else:
                ye = F.conv1d(xe.reshape(B, E * C, T), w, padding=U // 2, groups=E)
            return self._scatter(ye.view(B, E, O, T))
        if self.kind == "up":
            w = W.permute(0, 3, 2, 1).reshape(E * C, O, U)
            if self.time_padding == "replicate":
                # one replicated input frame on each side; the blur then reads the transposed conv's own outputs
                # one step beyond each end (2T+3 of them) instead of zeros
                xr = pad_time(xe.reshape(B, E * C, T), 1, "replicate")
                z = F.conv_transpose1d(xr, w, stride=2, groups=E)[..., 1:-1]  # (B, E*O, 2T+3)
                zp = self._scatter(z.reshape(B, E, O, -1))
            else:
                z = F.conv_transpose1d(xe.reshape(B, E * C, T), w, stride=2, groups=E)  # (B, E*O, 2T+U-2)
                zp = F.pad(self._scatter(z.view(B, E, O, -1)), (1, 1))
            n = 2 * T
            return .25 * zp[..., 0:n] + .75 * zp[..., 1:n + 1] + .75 * zp[..., 2:n + 2] + .25 * zp[..., 3:n + 3]
        if self.kind == "down":
            pad = 2 if U == 3 else 1
            xp = F.pad(xe, (pad, pad))
            L = T + 2 * pad - 3
            xb = (xp[..., 0:L] + 3 * xp[..., 1:L + 1] + 3 * xp[..., 2:L + 2] + xp[..., 3:L + 3]) / 8
            w = W.permute(0, 2, 3, 1).reshape(E * O, C, U)
            ye = F.conv1d(xb.reshape(B, E * C, L), w, stride=2, groups=E)
            return self._scatter(ye.view(B, E, O, -1))
        raise ValueError(self.kind)


def _keep_conv(c_in, c_out, U, neighbours) -> EdgeConv:
    if U == 1:
        out_idx = in_idx = list(range(len(neighbours)))
        scale = [1 / math.sqrt(c_in)] * len(out_idx)
    else:
        out_idx, in_idx = keep_edges(neighbours)
        scale = [1 / math.sqrt(c_in * len(neighbours[j]) * U) for j in out_idx]
    return EdgeConv("keep", c_in, c_out, U, out_idx, in_idx, len(neighbours), scale)


def _up_conv(c_in, c_out, fine: Level) -> EdgeConv:
    f_idx, c_idx = up_edges(fine.pool, fine.entities)
    scale = [1 / math.sqrt(c_in * len(fine.pool[c]) * 3) for c in c_idx]
    return EdgeConv("up", c_in, c_out, 3, f_idx, c_idx, fine.entities, scale)


def _down_conv(c_in, c_out, fine: Level, U: int) -> EdgeConv:
    out_idx, in_idx = [], []
    for c, group in enumerate(fine.pool):
        members = group if U == 3 else group[-1:]  # pool_dist_1 / pool_dist_0 (last fine edge of each group)
        for f in members:
            out_idx.append(c)
            in_idx.append(f)
    sizes = {c: (len(g) if U == 3 else 1) for c, g in enumerate(fine.pool)}
    scale = [1 / math.sqrt(c_in * sizes[c] * U) for c in out_idx]
    return EdgeConv("down", c_in, c_out, U, out_idx, in_idx, len(fine.pool), scale)


class ModLayer(nn.Module):
    """Modulated layer of G: s = w (Wm/sqrt(512))^T + bm; y = conv(x * s); then data demod (unbiased std over (J,T),
    no eps) + fused lrelu for keep/up convs, or + bias + upsampled/unpooled skip for to-motion layers."""

    def __init__(self, conv: EdgeConv, c_in: int, c_out: int, to_motion: bool, latent: int = 512,
                 unpool: torch.Tensor | None = None):
        super().__init__()
        self.conv = conv
        self.mod_weight = nn.Parameter(torch.randn(c_in, latent))
        self.mod_bias = nn.Parameter(torch.ones(c_in))
        self.mod_scale = 1 / math.sqrt(latent)
        self.bias = nn.Parameter(torch.zeros(c_out))
        self.to_motion = to_motion
        if unpool is not None:
            self.register_buffer("unpool", unpool, persistent=False)
        else:
            self.unpool = None

    def style(self, w: torch.Tensor) -> torch.Tensor:
        return w @ (self.mod_weight * self.mod_scale).t() + self.mod_bias

    def forward(self, x: torch.Tensor, w: torch.Tensor, skip: torch.Tensor | None = None) -> torch.Tensor:
        s = self.style(w)
        y = self.conv(x * s[:, None, :, None])  # (B, J, O, T)
        if not self.to_motion:
            y = y / y.std(dim=(1, 3), keepdim=True)
            return lrelu_act_c(y, self.bias)
        y = y + self.bias.view(1, 1, -1, 1)
        if skip is not None:
            sp = pad_time(skip, 1, self.conv.time_padding)
            T = skip.shape[-1]
            even = .25 * sp[..., 0:T] + .75 * sp[..., 1:T + 1]
            odd = .75 * sp[..., 1:T + 1] + .25 * sp[..., 2:T + 2]
            up = torch.stack([even, odd], -1).flatten(-2)  # (B, Jc, 4, 2T)
            y = y + torch.einsum("bjct,fj->bfct", up, self.unpool)
        return y


def _k(name: str) -> str:
    """ModuleDict key of a MODEL_FORMAT layer name ('.' is not allowed in module names)."""
    return name.replace(".", "_")


class Generator(nn.Module):
    """MoDi generator (spec §3) on `levels` (coarse -> fine, from hierarchy.build_hierarchy).

    channels: per level, coarse -> fine (official [256,128,64,64,32]); frames: per level ([4,8,16,32,64]).
    time_padding: "zeros" (official) or "replicate" (keep convs, up convs and the to-motion skip upsampling pad
    time with the edge frames; MODEL_FORMAT.md "time_padding"; the encoder and discriminator stay zero-padded).
    forward(styles) takes a list of one or two z (B, 512) (mixing), or W+ via `synthesis`; output (B, 4, J, T_L)."""

    def __init__(self, levels: list[Level], channels: list[int], frames: list[int], latent: int = 512,
                 n_mlp: int = 8, lr_mlp: float = 0.01, time_padding: str = "zeros"):
        super().__init__()
        assert len(channels) == len(levels) == len(frames)
        if time_padding not in ("zeros", "replicate"):
            raise ValueError(f"time_padding must be 'zeros' (official) or 'replicate', found {time_padding!r}")
        self.time_padding = time_padding
        self.levels, self.channels, self.frames = levels, list(channels), list(frames)
        self.latent, self.n_mlp, self.lr_mlp = latent, n_mlp, lr_mlp
        L = len(levels)
        self.n_latent = 3 * (L - 1) + 2
        self.mapping = nn.ModuleList([EqualLinear(latent, latent, lr_mul=lr_mlp, activate=True)
                                      for _ in range(n_mlp)])
        C = channels
        self.const = nn.Parameter(torch.randn(C[0], levels[0].entities, frames[0]))
        self.layers = nn.ModuleDict()
        self.layer_rows: list[tuple[str, int]] = []
        self.layers[_k("conv1")] = ModLayer(_keep_conv(C[0], C[0], 3, levels[0].neighbours), C[0], C[0], False, latent)
        self.layers[_k("to_motion.0")] = ModLayer(_keep_conv(C[0], 4, 1, levels[0].neighbours), C[0], 4, True, latent)
        self.layer_rows += [("conv1", 0), ("to_motion.0", 1)]
        for l in range(1, L):
            n = 3 * (l - 1)
            up = torch.tensor(unpool_matrix(levels[l], levels[l - 1].entities), dtype=torch.float32)
            self.layers[_k(f"convs.{n}")] = ModLayer(_up_conv(C[l - 1], C[l], levels[l]), C[l - 1], C[l], False, latent)
            self.layers[_k(f"convs.{n + 1}")] = ModLayer(_keep_conv(C[l], C[l], 3, levels[l].neighbours), C[l], C[l],
                                                     False, latent)
            self.layers[_k(f"convs.{n + 2}")] = ModLayer(_keep_conv(C[l], C[l], 3, levels[l].neighbours), C[l], C[l],
                                                     False, latent)
            self.layers[_k(f"to_motion.{l}")] = ModLayer(_keep_conv(C[l], 4, 1, levels[l].neighbours), C[l], 4, True,
                                                     latent, unpool=up)
            self.layer_rows += [(f"convs.{n}", 3 * l - 2), (f"convs.{n + 1}", 3 * l - 2),
                                (f"convs.{n + 2}", 3 * l - 1), (f"to_motion.{l}", 3 * l + 1)]
        if time_padding != "zeros":
            for m in self.modules():
                if isinstance(m, EdgeConv):
                    m.time_padding = time_padding

    def map(self, z: torch.Tensor) -> torch.Tensor:
        """Mapping network: z (B, 512) -> w (B, 512) (PixelNorm over the last axis, then n_mlp EqualLinear)."""
        x = z * torch.rsqrt(torch.mean(z * z, dim=1, keepdim=True) + 1e-8)
        for m in self.mapping:
            x = m(x)
        return x

    def wplus(self, styles: list[torch.Tensor], inject_index: int | None = None,
              rng: random.Random | None = None) -> torch.Tensor:
        """W+ (B, n_latent, 512) from one or two z; two z mix at inject_index (random in [1, n_latent-1])."""
        ws = [self.map(s) for s in styles]
        if len(ws) == 1:
            return ws[0].unsqueeze(1).repeat(1, self.n_latent, 1)
        if inject_index is None:
            inject_index = (rng or random).randint(1, self.n_latent - 1)
        a = ws[0].unsqueeze(1).repeat(1, inject_index, 1)
        b = ws[1].unsqueeze(1).repeat(1, self.n_latent - inject_index, 1)
        return torch.cat([a, b], 1)

    def synthesis(self, wp: torch.Tensor) -> torch.Tensor:
        """W+ (B, n_latent, 512) -> normalised motion (B, 4, J_L, T_L)."""
        B = wp.shape[0]
        x = self.const.transpose(0, 1).unsqueeze(0).expand(B, -1, -1, -1)  # (B, J0, C0, T0)
        skip = None
        for name, row in self.layer_rows:
            layer = self.layers[_k(name)]
            if name.startswith("to_motion"):
                skip = layer(x, wp[:, row], skip)
            else:
                x = layer(x, wp[:, row])
        return skip.transpose(1, 2)

    def forward(self, styles: list[torch.Tensor], inject_index: int | None = None,
                rng: random.Random | None = None, return_latents: bool = False):
        wp = self.wplus(styles, inject_index, rng)
        out = self.synthesis(wp)
        return (out, wp) if return_latents else out

    @torch.no_grad()
    def export_tensors(self, dtype: torch.dtype = torch.float32) -> dict[str, torch.Tensor]:
        """MODEL_FORMAT tensors (float32 unless dtype is given, contiguous): scales baked in, weights (E, U, O, C)."""
        t: dict[str, torch.Tensor] = {}
        for k, m in enumerate(self.mapping):
            w, b = m.effective()
            t[f"mapping.{k}.weight"], t[f"mapping.{k}.bias"] = w, b
        t["const"] = self.const
        for name, _ in self.layer_rows:
            layer = self.layers[_k(name)]
            t[f"{name}.modulation.weight"] = layer.mod_weight * layer.mod_scale
            t[f"{name}.modulation.bias"] = layer.mod_bias
            t[f"{name}.weight"] = layer.conv.effective_weight()
            t[f"{name}.bias"] = layer.bias
        return {k: v.detach().to(dtype).contiguous().clone() for k, v in t.items()}

    def make_meta(self, **kw) -> dict:
        """The model-format metadata (MODEL_FORMAT.md §1) of this G: `model_format.make_meta(**kw)` with this G's
        channels, frames, latent_dim, mapping_layers and time padding ("replicate": the key `"time_padding":
        "replicate"` and version 4; "zeros": no key, version 1). kw: name, joint_names, parents, offsets,
        offset_unit, fps, foot_joints, mean, std, provenance (and up_axis); the skeleton must give this G's levels."""
        from .model_format import ModelFormatError, make_meta
        for k in ("channels", "frames", "latent_dim", "mapping_layers", "time_padding"):
            if k in kw:
                raise TypeError(f"Generator.make_meta: '{k}' is the generator's own, not an argument")
        meta = make_meta(channels=self.channels, frames=self.frames, latent_dim=self.latent,
                         mapping_layers=self.n_mlp, time_padding=self.time_padding, **kw)
        if levels_to_json(self.levels, self.channels, self.frames) != meta["levels"]:
            raise ModelFormatError("Generator.make_meta: the skeleton's hierarchy (joint_names, parents, foot_joints) "
                                   "is not this generator's")
        return meta

    @classmethod
    def from_model(cls, tensors: dict, meta: dict, levels: list[Level] | None = None) -> "Generator":
        """The generator of a model file (tensors, meta as `model_format.read_model` gives them): the metadata's
        levels, channels, frames, latent_dim, mapping_layers and time padding (`model_format.time_padding`:
        "zeros" when the key is absent), parameters from the tensors (`load_export_tensors`). levels: the
        hierarchy, recomputed from the metadata's skeleton when not given. float32, train mode (call .eval())."""
        from .model_format import time_padding
        if levels is None:
            sk = meta["skeleton"]
            levels = build_hierarchy(sk["parents"], sorted(sk["joint_names"].index(n) for n in sk["foot_joints"]))
        G = cls(levels, [lv["channels"] for lv in meta["levels"]], [lv["frames"] for lv in meta["levels"]],
                int(meta["latent_dim"]), int(meta["mapping_layers"]), time_padding=time_padding(meta))
        G.load_export_tensors(tensors)
        return G

    @torch.no_grad()
    def load_export_tensors(self, t: dict) -> None:
        """Inverse of `export_tensors`: set the raw parameters from MODEL_FORMAT tensors (divides the baked scales
        out again; exact up to one float32 rounding per value). The time padding is the G's own (see
        `from_model` to take a file's)."""
        def get(name):
            v = t[name]
            return torch.as_tensor(v).to(self.const.dtype)
        for k, m in enumerate(self.mapping):
            m.weight.copy_(get(f"mapping.{k}.weight") / m.scale)
            m.bias.copy_(get(f"mapping.{k}.bias") / m.lr_mul)
        self.const.copy_(get("const"))
        for name, _ in self.layer_rows:
            layer = self.layers[_k(name)]
            layer.mod_weight.copy_(get(f"{name}.modulation.weight") / layer.mod_scale)
            layer.mod_bias.copy_(get(f"{name}.modulation.bias"))
            layer.conv.weight.copy_(get(f"{name}.weight") / layer.conv.scale.view(-1, 1, 1, 1))
            layer.bias.copy_(get(f"{name}.bias"))


class ConvLayer(nn.Module):
    """D conv (EqualConv) + optional fused lrelu with bias; bias exists only when activated."""

    def __init__(self, conv: EdgeConv, c_out: int, activate: bool = True):
        super().__init__()
        self.conv = conv
        self.bias = nn.Parameter(torch.zeros(c_out)) if activate else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv(x)
        return lrelu_act_c(y, self.bias) if self.bias is not None else y


class ResBlock(nn.Module):
    """D residual block from level l (fine) to l-1: n_inplace keep convs (C_in -> C_in), a down conv (C_in -> C_out),
    plus a 1x1 down skip (pool_dist_0, no bias/act); output (main + skip)/sqrt(2)."""

    def __init__(self, c_in: int, c_out: int, fine: Level, n_inplace: int = 2):
        super().__init__()
        self.keeps = nn.ModuleList([ConvLayer(_keep_conv(c_in, c_in, 3, fine.neighbours), c_in)
                                    for _ in range(n_inplace)])
        self.down = ConvLayer(_down_conv(c_in, c_out, fine, 3), c_out)
        self.skip = ConvLayer(_down_conv(c_in, c_out, fine, 1), c_out, activate=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = x
        for k in self.keeps:
            y = k(y)
        return (self.down(y) + self.skip(x)) / SQRT2


class Discriminator(nn.Module):
    """Skeleton-aware discriminator (spec §4.1, MODEL_FORMAT.md §7), gathered. Input (B, 4, J_L, T_L) -> logits
    (B, 1).

    levels (coarse -> fine), channels and frames per level; n_inplace keep convs per residual block (official 2,
    stored as `keep_convs`); stddev_group: the minibatch-stddev group size (official 4). `export_tensors()` gives
    the `discriminator.*` tensors of §7 and `meta_section()` its metadata object."""

    def __init__(self, levels: list[Level], channels: list[int], frames: list[int], n_inplace: int = 2,
                 stddev_group: int = 4):
        super().__init__()
        L = len(levels)
        C = channels
        self.levels, self.channels, self.frames = levels, list(channels), list(frames)
        self.keep_convs = n_inplace
        self.stddev_group = stddev_group
        self.block_levels = list(range(L - 1, 0, -1))  # block at level l goes l -> l-1
        self.first = ConvLayer(_keep_conv(4, C[-1], 1, levels[-1].neighbours), C[-1])
        self.blocks = nn.ModuleList([ResBlock(C[l], C[l - 1], levels[l], n_inplace) for l in range(L - 1, 0, -1)])
        self.final_conv = ConvLayer(_keep_conv(C[0] + 1, C[0], 3, levels[0].neighbours), C[0])
        self.final_linear = nn.Sequential(
            EqualLinear(C[0] * levels[0].entities * frames[0], C[0], activate=True), EqualLinear(C[0], 1))

    @classmethod
    def from_meta(cls, meta: dict, levels: list[Level]) -> "Discriminator":
        """An (uninitialised) discriminator with the structure of a model file's `"discriminator"` section."""
        d = meta["discriminator"]
        return cls(levels, d["channels"], [lv["frames"] for lv in meta["levels"]], int(d["keep_convs"]),
                   int(d["stddev_group"]))

    def forward(self, x: torch.Tensor, stddev_splits: int = 1) -> torch.Tensor:
        """x (B, 4, J, T) -> (B, 1). `stddev_splits` > 1 scores that many equal, independent batches stacked along
        B in one call: the convs are per sample, and the minibatch-stddev feature is computed within each part, so
        the result equals separate calls on the parts (the trainer scores [fake; real] this way)."""
        y = self.first(x.transpose(1, 2))  # internal layout (B, J, C, T)
        for b in self.blocks:
            y = b(y)
        if y.shape[0] % stddev_splits:
            raise ValueError(f"batch {y.shape[0]} does not split into {stddev_splits} equal parts")
        s = torch.cat([self._stddev(part) for part in y.chunk(stddev_splits)]) if stddev_splits > 1 \
            else self._stddev(y)
        y = self.final_conv(torch.cat([y, s], 2))
        return self.final_linear(y.transpose(1, 2).flatten(1))  # flatten in official (C, J, T) order

    def _stddev(self, y: torch.Tensor) -> torch.Tensor:
        """Minibatch stddev feature (B, J, 1, T) of one batch y (B, J, C, T), groups of min(B, 4) (official)."""
        B, J, C, T = y.shape
        g = min(B, self.stddev_group)
        s = y.view(g, -1, 1, J, C, T)
        s = torch.sqrt(s.var(0, unbiased=False) + 1e-8).mean([2, 3, 4], keepdim=True).squeeze(2)  # (B/g,1,1,1)
        return s.repeat(g, J, 1, T)

    def meta_section(self, training: dict | None = None) -> dict:
        """The metadata `"discriminator"` object of this discriminator (MODEL_FORMAT.md §7)."""
        from .model_format import make_discriminator_meta
        return make_discriminator_meta(channels=self.channels, keep_convs=self.keep_convs,
                                       stddev_group=self.stddev_group, training=training)

    def _named_convs(self):
        """(our tensor prefix, ConvLayer) for every conv, in MODEL_FORMAT.md §7 order."""
        out = [("discriminator.from_motion", self.first)]
        for l, b in zip(self.block_levels, self.blocks):
            out += [(f"discriminator.down.{l}.keep.{k}", c) for k, c in enumerate(b.keeps)]
            out += [(f"discriminator.down.{l}.conv", b.down), (f"discriminator.down.{l}.skip", b.skip)]
        out.append(("discriminator.final_conv", self.final_conv))
        return out

    @torch.no_grad()
    def export_tensors(self, dtype: torch.dtype = torch.float32) -> dict[str, torch.Tensor]:
        """The `discriminator.*` tensors of MODEL_FORMAT.md §7 (scales baked in; conv weights (E, U, O, C), the
        final conv's input channel C[0] = the stddev channel; final linears (out, in) × 1/√in)."""
        t: dict[str, torch.Tensor] = {}
        for name, layer in self._named_convs():
            t[f"{name}.weight"] = layer.conv.effective_weight()
            if layer.bias is not None:
                t[f"{name}.bias"] = layer.bias
        for k, lin in enumerate(self.final_linear):
            t[f"discriminator.final_linear.{k}.weight"], t[f"discriminator.final_linear.{k}.bias"] = lin.effective()
        return {k: v.detach().to(dtype).contiguous().clone() for k, v in t.items()}

    @torch.no_grad()
    def load_export_tensors(self, t: dict) -> None:
        """Inverse of `export_tensors` (divides the baked scales out; exact up to one float rounding per value)."""
        dt = self.final_linear[0].weight.dtype

        def get(name):
            return torch.as_tensor(t[name]).to(dt)
        for name, layer in self._named_convs():
            layer.conv.weight.copy_(get(f"{name}.weight") / layer.conv.scale.view(-1, 1, 1, 1).to(dt))
            if layer.bias is not None:
                layer.bias.copy_(get(f"{name}.bias"))
        for k, lin in enumerate(self.final_linear):
            lin.weight.copy_(get(f"discriminator.final_linear.{k}.weight") / lin.scale)
            lin.bias.copy_(get(f"discriminator.final_linear.{k}.bias") / lin.lr_mul)


class Encoder(nn.Module):
    """MoDi encoder E (spec §4.2, MODEL_FORMAT.md §6) in the gathered layout, trainable.

    levels (coarse -> fine, hierarchy.build_hierarchy), channels per level (may differ from G's), frames per level;
    latent D and n_latent: the W+ shape of the generator it inverts; stop_level S: residual blocks run from level
    L-1 down to S (official latent_rec_idx = L - S, 4 -> S = 1 for 5 levels); keep_convs per block (official 1);
    hidden: the predictor's first width (official n_latent * latent = 7168).
    forward(x (B, 4, J_L, T_L) normalised, mask) -> W+ (B, n_latent, D).
    """

    def __init__(self, levels: list[Level], channels: list[int], frames: list[int], latent: int = 512,
                 n_latent: int | None = None, stop_level: int = 1, keep_convs: int = 1, hidden: int | None = None):
        super().__init__()
        L = len(levels)
        if not (len(channels) == L == len(frames)):
            raise ValueError(f"{L} levels; channels {len(channels)}, frames {len(frames)}")
        if not 0 <= stop_level <= L - 1:
            raise ValueError(f"stop_level must be in [0, {L - 1}], found {stop_level}")
        C = list(channels)
        self.levels, self.channels, self.frames = levels, C, list(frames)
        self.latent = latent
        self.n_latent = n_latent if n_latent is not None else 3 * (L - 1) + 2
        self.hidden = hidden if hidden is not None else self.n_latent * latent
        self.stop_level, self.keep_convs = stop_level, keep_convs
        self.block_levels = list(range(L - 1, stop_level, -1))  # block at level l goes l -> l-1
        self.first = ConvLayer(_keep_conv(4, C[-1], 1, levels[-1].neighbours), C[-1])
        self.blocks = nn.ModuleList([ResBlock(C[l], C[l - 1], levels[l], keep_convs) for l in self.block_levels])
        S = stop_level
        self.in_dim = C[S] * levels[S].entities * frames[S]
        self.predictor = nn.ModuleList([EqualLinear(self.in_dim, self.hidden, activate=True),
                                        EqualLinear(self.hidden, self.n_latent * latent)])

    @classmethod
    def from_meta(cls, meta: dict, levels: list[Level]) -> "Encoder":
        """An (uninitialised) encoder with the structure of a model file's `"encoder"` section."""
        enc = meta["encoder"]
        return cls(levels, enc["channels"], [lv["frames"] for lv in meta["levels"]], int(meta["latent_dim"]),
                   int(enc["n_latent"]), int(enc["stop_level"]), int(enc["keep_convs"]), int(enc["hidden"]))

    def forward(self, x: torch.Tensor, mask=None) -> torch.Tensor:
        """x (B, 4, J_L, T_L) normalised -> W+ (B, n_latent, latent). mask: None, a spec 'prefix:K' / 'inbetween:K'
        / 'none' (spec §11), or keep factors (T,) / (B, T) multiplied into x (0 = the frame is hidden)."""
        if mask is not None:
            if isinstance(mask, str):
                from .model_format import frame_keep
                mask = torch.as_tensor(frame_keep(mask, x.shape[-1]), dtype=x.dtype, device=x.device)
            keep = torch.as_tensor(mask, device=x.device).to(x.dtype)
            x = x * (keep.view(-1, 1, 1, x.shape[-1]) if keep.dim() == 2 else keep.view(1, 1, 1, -1))
        y = self.first(x.transpose(1, 2))  # internal layout (B, J, C, T)
        for b in self.blocks:
            y = b(y)
        flat = y.transpose(1, 2).flatten(1)  # official (C, J, T) order
        return self.predictor[1](self.predictor[0](flat)).view(x.shape[0], self.n_latent, self.latent)

    def meta_section(self, training: dict | None = None) -> dict:
        """The metadata `"encoder"` object of this encoder (MODEL_FORMAT.md §6)."""
        from .model_format import make_encoder_meta
        return make_encoder_meta(channels=self.channels, stop_level=self.stop_level, keep_convs=self.keep_convs,
                                 hidden=self.hidden, n_latent=self.n_latent, training=training)

    def _named_convs(self):
        """(our tensor prefix, ConvLayer) for every conv, in MODEL_FORMAT.md §6 order."""
        out = [("encoder.from_motion", self.first)]
        for l, b in zip(self.block_levels, self.blocks):
            out += [(f"encoder.down.{l}.keep.{k}", c) for k, c in enumerate(b.keeps)]
            out += [(f"encoder.down.{l}.conv", b.down), (f"encoder.down.{l}.skip", b.skip)]
        return out

    @torch.no_grad()
    def export_tensors(self, dtype: torch.dtype = torch.float32) -> dict[str, torch.Tensor]:
        """The `encoder.*` tensors of MODEL_FORMAT.md §6 (scales baked in; conv weights (E, U, O, C))."""
        t: dict[str, torch.Tensor] = {}
        for name, layer in self._named_convs():
            t[f"{name}.weight"] = layer.conv.effective_weight()
            if layer.bias is not None:
                t[f"{name}.bias"] = layer.bias
        for k, lin in enumerate(self.predictor):
            t[f"encoder.predictor.{k}.weight"], t[f"encoder.predictor.{k}.bias"] = lin.effective()
        return {k: v.detach().to(dtype).contiguous().clone() for k, v in t.items()}

    @torch.no_grad()
    def load_export_tensors(self, t: dict) -> None:
        """Inverse of `export_tensors` (divides the baked scales out; exact up to one float rounding per value)."""
        dt = self.predictor[0].weight.dtype

        def get(name):
            return torch.as_tensor(t[name]).to(dt)
        for name, layer in self._named_convs():
            layer.conv.weight.copy_(get(f"{name}.weight") / layer.conv.scale.view(-1, 1, 1, 1).to(dt))
            if layer.bias is not None:
                layer.bias.copy_(get(f"{name}.bias"))
        for k, lin in enumerate(self.predictor):
            lin.weight.copy_(get(f"encoder.predictor.{k}.weight") / lin.scale)
            lin.bias.copy_(get(f"encoder.predictor.{k}.bias") / lin.lr_mul)


def ancestors(parents: list[int], joints: list[int]) -> list[int]:
    """Sorted set of `joints` and all their ancestors."""
    keep = set()
    for j in joints:
        while j >= 0 and j not in keep:
            keep.add(j)
            j = parents[j]
    return sorted(keep)


def edge_fk_torch(quats: torch.Tensor, root_pos: torch.Tensor, offsets: torch.Tensor,
                  parents: list[int], only: list[int] | None = None) -> torch.Tensor:
    """Edge FK (spec §2.3) in torch. quats (B, J, T, 4) (normalised here), root_pos (B, T, 3),
    offsets (J, 3) -> joint positions (B, J, T, 3) in the offsets' unit. With `only` (joint list), returns just those
    joints (B, len(only), T, 3), computing only them and their ancestors."""
    need = ancestors(parents, only) if only is not None else list(range(len(parents)))
    quats = quats[:, need]
    remap = {j: k for k, j in enumerate(need)}
    sub_parents = [remap[parents[j]] if parents[j] >= 0 else -1 for j in need]
    offsets = offsets[need]
    parents = sub_parents
    q = quats / quats.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    R = torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1).view(*q.shape[:-1], 3, 3)
    Rw: list[torch.Tensor] = [None] * len(parents)  # type: ignore
    pw: list[torch.Tensor] = [None] * len(parents)  # type: ignore
    for i, p in enumerate(parents):
        if p < 0:
            Rw[i], pw[i] = R[:, i], root_pos
        else:
            Rw[i] = Rw[p] @ R[:, i]
            pw[i] = pw[p] + torch.einsum("ntab,b->nta", Rw[i], offsets[i])
    out = torch.stack(pw, 1)
    if only is not None:
        out = out[:, [remap[j] for j in only]]
    return out


def decode_positions(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor, offsets: torch.Tensor,
                     parents: list[int], only: list[int] | None = None) -> torch.Tensor:
    """Normalised motion (B, 4, J_all, T) -> joint positions (B, J_skel, T, 3) in offset units (or only the joints
    listed in `only`). Un-normalise with (J_all, 4) tables, root = cumsum of the velocity entity (index J_skel)."""
    raw = x * std.t()[None, :, :, None] + mean.t()[None, :, :, None]
    Js = len(parents)
    quats = raw[:, :, :Js].permute(0, 2, 3, 1)  # (B, J, T, 4)
    root = torch.cumsum(raw[:, :3, Js], dim=-1).transpose(1, 2)  # (B, T, 3)
    return edge_fk_torch(quats, root, offsets, parents, only)
