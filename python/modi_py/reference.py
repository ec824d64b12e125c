"""Independent PyTorch re-implementation of the OFFICIAL MoDi generator (reference §3, §5.2), written from the spec.

`OfficialGenerator` holds the official parameters with the official state_dict key names and shapes: dense masked
5-D conv weights `(1, O, C, Ja, Jb, U)` with `mask` and `scale`, `modulation.{weight,bias}`, `activate.bias`,
`blur.kernel`, `upsample.kernel`, `skeleton_unpool.weight`, `style.{1..8}`, `input.input`, `conv1`, `to_xyz1`,
`convs.N`, `to_xyzs.K`. It is initialised like the official code (weights randn, modulation bias 1, EqualLinear
randn/lr_mul, biases 0) and its forward follows the official code path: grouped conv3d with the entity-axis flip and
padding trick (keep convs), grouped transposed conv3d with temporal stride 2 + upfirdn blur pad (1, 1) (up convs),
data demodulation with the unbiased std and no epsilon, fused lrelu, ToXYZ with upfirdn upsample pad (2, 1) and the
L1-normalised skeleton unpool.

`official_to_modi(state_dict, ...)` converts an official state dict into OUR format (docs/MODEL_FORMAT.md): bakes
`weight·mask·scale`, gathers it on the edges and pre-scales the EqualLinear and modulation weights.

Sizes of the published model: `OFFICIAL_CHANNELS = [256, 128, 64, 64, 32]`, `OFFICIAL_FRAMES = [4, 8, 16, 32, 64]`.
"""

from __future__ import annotations

import math
import random
from typing import Optional

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .hierarchy import build_hierarchy
from . import model_format as mf

__all__ = ["OFFICIAL_CHANNELS", "OFFICIAL_FRAMES", "OfficialGenerator", "official_to_modi", "official_layer_prefix",
           "perturb_", "expected_masks"]

OFFICIAL_CHANNELS = [256, 128, 64, 64, 32]
OFFICIAL_FRAMES = [4, 8, 16, 32, 64]
BLUR = [1.0, 3.0, 3.0, 1.0]


def _upfirdn_time(x, kernel, up: int, pad0: int, pad1: int):
    """upfirdn along the last (time) axis: insert up-1 zeros after each sample, pad (pad0, pad1), convolve with the
    (flipped, i.e. true convolution) 1-D kernel. x (..., T) -> (..., T*up + pad0 + pad1 - K + 1)."""
    shp = x.shape
    x = x.reshape(-1, 1, shp[-1])
    if up > 1:
        x = torch.stack([x] + [torch.zeros_like(x)] * (up - 1), -1).reshape(x.shape[0], 1, -1)
    x = F.pad(x, (pad0, pad1))
    k = torch.flip(kernel.reshape(-1), [0]).to(x.dtype).view(1, 1, -1)
    y = F.conv1d(x, k)
    return y.reshape(shp[:-1] + (y.shape[-1],))


def _fused_lrelu(x, bias):
    return F.leaky_relu(x + bias.view(1, -1, *([1] * (x.ndim - 2))), 0.2) * math.sqrt(2.0)


class PixelNorm(nn.Module):
    """x · rsqrt(mean(x², dim=1) + 1e-8) (dim 1, as in the official code)."""

    def forward(self, x):
        return x * torch.rsqrt(torch.mean(x ** 2, dim=1, keepdim=True) + 1e-8)


class EqualLinear(nn.Module):
    """Official EqualLinear: weight randn(out, in)/lr_mul, bias bias_init; y = x (W·lr_mul/√in)ᵀ + b·lr_mul, with
    fused lrelu when activation is set."""

    def __init__(self, in_dim, out_dim, bias_init=0.0, lr_mul=1.0, activation=None):
        super().__init__()
        self.weight = nn.Parameter(torch.randn(out_dim, in_dim).div_(lr_mul))
        self.bias = nn.Parameter(torch.zeros(out_dim).fill_(bias_init))
        self.activation = activation
        self.scale = (1 / math.sqrt(in_dim)) * lr_mul
        self.lr_mul = lr_mul

    def forward(self, x):
        if self.activation:
            return _fused_lrelu(F.linear(x, self.weight * self.scale), self.bias * self.lr_mul)
        return F.linear(x, self.weight * self.scale, bias=self.bias * self.lr_mul)


class FusedLeakyReLU(nn.Module):
    def __init__(self, channel):
        super().__init__()
        self.bias = nn.Parameter(torch.zeros(channel))

    def forward(self, x):
        return _fused_lrelu(x, self.bias)


class Blur(nn.Module):
    """FIR blur after the transposed conv: kernel [1,3,3,1]/8·2 stored as (1, 4), pad (1, 1)."""

    def __init__(self):
        super().__init__()
        k = torch.tensor(BLUR)[None, :]
        self.register_buffer("kernel", k / k.sum() * 2)

    def forward(self, x):
        return _upfirdn_time(x, self.kernel, 1, 1, 1)


class Upsample(nn.Module):
    """Temporal ×2 FIR upsample of the ToXYZ skip: kernel (1, 4) [1,3,3,1]/8·2, up 2, pad (2, 1)."""

    def __init__(self):
        super().__init__()
        k = torch.tensor(BLUR)[None, :]
        self.register_buffer("kernel", k / k.sum() * 2)

    def forward(self, x):
        return _upfirdn_time(x, self.kernel, 2, 2, 1)


class SkeletonUnpool(nn.Module):
    """Entity unpool: weight (J_fine, J_coarse), 0/1 rows L1-normalised; y = weight @ x over the entity axis."""

    def __init__(self, pool: list, fine_entities: int):
        super().__init__()
        w = torch.zeros(fine_entities, len(pool))
        for c, group in enumerate(pool):
            for f in group:
                w[f, c] = 1
        self.weight = nn.Parameter(F.normalize(w, p=1), requires_grad=False)

    def forward(self, x):
        return torch.matmul(self.weight.to(x.dtype), x)


class ModulatedConv(nn.Module):
    """Official ModulatedConv (SkeletonAwareConv3DTraits): weight/mask (1, O, C, Ja, Jb, U), scale (1,1,1,Ja,1,1).

    keep: Ja = J_out, Jb = J_in, mask[.., j, i, :] = 1 for i in neighbours(j) (dist ⌊U/2⌋);
    up: Ja = J_coarse, Jb = J_fine, mask[.., c, f, :] = 1 for f in pool(c).
    """

    def __init__(self, in_channel, out_channel, kernel_size, style_dim, affectors: list, ja: int, jb: int,
                 demodulate=True, upsample=False):
        super().__init__()
        self.in_channel, self.out_channel, self.kernel_size = in_channel, out_channel, kernel_size
        self.upsample, self.demodulate = upsample, demodulate
        self.ja, self.jb = ja, jb
        if upsample:
            self.blur = Blur()
        self.weight = nn.Parameter(torch.randn(1, out_channel, in_channel, ja, jb, kernel_size))
        mask = torch.zeros_like(self.weight)
        for a, bs in enumerate(affectors):
            mask[..., a, bs, :] = 1
        self.mask = nn.Parameter(mask, requires_grad=False)
        fan_in = self.mask.sum([2, 4, 5], keepdim=True)  # over C, Jb, U
        assert (fan_in[0, :] == fan_in[0, 0]).all()
        self.scale = nn.Parameter(1 / fan_in[:, :1] ** 0.5, requires_grad=False)
        self.modulation = EqualLinear(style_dim, in_channel, bias_init=1)

    def forward(self, x, w, trace: Optional[dict] = None, name: str = ""):
        B, C, J, T = x.shape
        style = self.modulation(w).view(B, 1, C, 1, 1, 1)
        if trace is not None:
            trace[f"{name}.style"] = style.view(B, C)
            trace[f"{name}.input"] = x
        weight = self.scale * (self.weight * self.mask) * style  # (B, O, C, Ja, Jb, U)
        O, Ja, Jb, U = self.out_channel, self.ja, self.jb, self.kernel_size
        weight = weight.reshape(B * O, C, Ja, Jb, U)
        weight = torch.flip(weight, (2,))  # the official entity-axis flip (padding trick on the Ja axis)
        if self.upsample:
            inp = x.reshape(1, B * C, J, 1, T)  # coarse entity as depth
            wt = weight.view(B, O, C, Ja, Jb, U).transpose(1, 2).reshape(B * C, O, Ja, Jb, U)
            out = F.conv_transpose3d(inp, wt, padding=(Ja - 1, 0, 0), stride=(1, 1, 2), groups=B)
            out = out.view(B, O, out.shape[-2], out.shape[-1])  # (B, O, Jb, 2T+1)
            out = self.blur(out)
        else:
            inp = x.reshape(1, B * C, 1, J, T)
            out = F.conv3d(inp, weight, padding=(Ja - 1, 0, U // 2), groups=B)  # (1, B*O, Ja, 1, T)
            out = out.view(B, O, Ja, out.shape[-1])
        if self.demodulate:
            if trace is not None:
                trace[f"{name}.pre_demod"] = out
            out = out / out.std((2, 3), keepdim=True)
        return out


class StyledConv(nn.Module):
    def __init__(self, *args, **kwargs):
        super().__init__()
        self.conv = ModulatedConv(*args, **kwargs)
        self.activate = FusedLeakyReLU(self.conv.out_channel)

    def forward(self, x, w, trace=None, name=""):
        out = self.activate(self.conv(x, w, trace, name))
        if trace is not None:
            trace[f"{name}.output"] = out
        return out


class ToXYZ(nn.Module):
    """Official ToXYZ: ModulatedConv(C -> 4, U=1, no demod) + bias (1,4,1,1) + unpool(upsample(skip))."""

    def __init__(self, in_channel, style_dim, n_entities, upsample=True, skip_pool=None, n_ch=4):
        super().__init__()
        if upsample:
            self.upsample = Upsample()
            self.skeleton_unpool = SkeletonUnpool(skip_pool, n_entities)
        self.conv = ModulatedConv(in_channel, n_ch, 1, style_dim, [[j] for j in range(n_entities)], n_entities,
                                  n_entities, demodulate=False)
        self.bias = nn.Parameter(torch.zeros(1, n_ch, 1, 1))

    def forward(self, x, w, skip=None, trace=None, name=""):
        out = self.conv(x, w, trace, name) + self.bias
        if skip is not None:
            if trace is not None:
                trace[f"skip_in.{name.split('.')[-1]}"] = skip
            out = out + self.skeleton_unpool(self.upsample(skip))
        if trace is not None:
            trace[f"{name}.output"] = out
        return out


class ConstantInput(nn.Module):
    def __init__(self, channel, size):
        super().__init__()
        self.input = nn.Parameter(torch.randn(1, channel, size[0], size[1]))

    def forward(self, batch):
        return self.input.repeat(batch, 1, 1, 1)


def expected_masks(levels: list) -> dict:
    """Affector lists per official module: {'conv1': ..., 'to_xyz1': ..., 'convs.N': ..., 'to_xyzs.K': ...}."""
    out = {"conv1": levels[0].neighbours, "to_xyz1": [[j] for j in range(levels[0].entities)]}
    for l in range(1, len(levels)):
        n = 3 * (l - 1)
        out[f"convs.{n}"] = levels[l].pool
        out[f"convs.{n + 1}"] = out[f"convs.{n + 2}"] = levels[l].neighbours
        out[f"to_xyzs.{l - 1}"] = [[j] for j in range(levels[l].entities)]
    return out


class OfficialGenerator(nn.Module):
    """The official Generator (skeleton-aware conv3, Edge entities, glob_pos, foot contact, n_inplace_conv = 2).

    parents, feet: the finest skeleton (entity indices). channels, frames: per level coarse -> fine (the skeleton
    must give len(channels) levels). forward(styles) -> (motion (B, 4, J, T) or list of sub-motions, W+).
    """

    def __init__(self, parents: list, feet: list, channels: list = OFFICIAL_CHANNELS,
                 frames: list = OFFICIAL_FRAMES, style_dim: int = 512, n_mlp: int = 8, lr_mlp: float = 0.01):
        super().__init__()
        self.levels = build_hierarchy(parents, feet)
        L = len(self.levels)
        if len(channels) != L or len(frames) != L:
            raise ValueError(f"skeleton gives {L} levels; channels {len(channels)}, frames {len(frames)}")
        self.channels, self.frames, self.style_dim = list(channels), list(frames), style_dim
        J = [lv.entities for lv in self.levels]
        self.style = nn.Sequential(PixelNorm(), *[EqualLinear(style_dim, style_dim, lr_mul=lr_mlp,
                                                              activation="fused_lrelu") for _ in range(n_mlp)])
        self.input = ConstantInput(channels[0], (J[0], frames[0]))
        self.conv1 = StyledConv(channels[0], channels[0], 3, style_dim, self.levels[0].neighbours, J[0], J[0])
        self.to_xyz1 = ToXYZ(channels[0], style_dim, J[0], upsample=False)
        self.convs = nn.ModuleList()
        self.to_xyzs = nn.ModuleList()
        for l in range(1, L):
            lv = self.levels[l]
            self.convs.append(StyledConv(channels[l - 1], channels[l], 3, style_dim, lv.pool, J[l - 1], J[l],
                                         upsample=True))
            for _ in range(2):
                self.convs.append(StyledConv(channels[l], channels[l], 3, style_dim, lv.neighbours, J[l], J[l]))
            self.to_xyzs.append(ToXYZ(channels[l], style_dim, J[l], skip_pool=lv.pool))
        self.n_latent = 3 * (L - 1) + 2

    def mean_latent(self, z):
        """Truncation centre from given z samples (N, 512) -> (1, 512)."""
        return self.style(z).mean(0, keepdim=True)

    def forward(self, styles: list, inject_index: Optional[int] = None, truncation: float = 1.0,
                truncation_latent=None, input_is_latent: bool = False, return_sub_motions: bool = False,
                trace: Optional[dict] = None):
        """Official Generator.forward. styles: list of 1 or 2 tensors (B, 512) (z, or w with input_is_latent),
        or one W+ (B, n_latent, 512). trace: optional dict of intermediates under OUR layer names."""
        if not input_is_latent:
            styles = [self.style(s) for s in styles]
        if truncation < 1:
            styles = [truncation_latent + truncation * (s - truncation_latent) for s in styles]
        if len(styles) < 2:
            latent = styles[0] if styles[0].ndim == 3 else styles[0].unsqueeze(1).repeat(1, self.n_latent, 1)
        else:
            if inject_index is None:
                inject_index = random.randint(1, self.n_latent - 1)
            latent = torch.cat([styles[0].unsqueeze(1).repeat(1, inject_index, 1),
                                styles[1].unsqueeze(1).repeat(1, self.n_latent - inject_index, 1)], 1)
        out = self.input(latent.shape[0])
        out = self.conv1(out, latent[:, 0], trace, "conv1")
        skip = self.to_xyz1(out, latent[:, 1], trace=trace, name="to_motion.0")
        motions = [skip]
        i = 1
        for k, to_xyz in enumerate(self.to_xyzs):
            out = self.convs[i - 1](out, latent[:, i], trace, f"convs.{i - 1}")
            for j in range(i, i + 2):
                out = self.convs[j](out, latent[:, j], trace, f"convs.{j}")
            skip = to_xyz(out, latent[:, i + 3], skip, trace, f"to_motion.{k + 1}")
            motions.append(skip)
            i += 3
        return (motions if return_sub_motions else skip), latent


def perturb_(model: OfficialGenerator, seed: int, bias_scale: float = 0.3) -> OfficialGenerator:
    """Give the zero/one-initialised biases random values (for tests and goldens), in place; masked-out weight
    entries stay random junk like in a trained checkpoint."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith("modulation.bias"):
                p.copy_(1 + bias_scale * torch.randn(p.shape, generator=g))
            elif name.endswith("bias"):
                p.copy_(bias_scale * torch.randn(p.shape, generator=g) / (0.01 if name.startswith("style") else 1))
    return model


def official_layer_prefix(our_name: str) -> str:
    """Official module prefix of one of our layer names (to_motion.0 -> to_xyz1, to_motion.l -> to_xyzs.{l-1})."""
    if our_name == "to_motion.0":
        return "to_xyz1"
    if our_name.startswith("to_motion."):
        return f"to_xyzs.{int(our_name.split('.')[1]) - 1}"
    return our_name


def official_to_modi(state_dict: dict, *, joint_names: list, parents: list, offsets, offset_unit: str,
                     foot_joints: list, mean, std, provenance: dict, fps: float = 30.0, name: str = "modi",
                     n_mlp: int = 8, lr_mlp: float = 0.01, dtype=np.float32) -> tuple:
    """Convert an official generator state dict (g_ema) to OUR format: returns (tensors: name -> np.float32, meta).

    The conversion is computed in float64; dtype=np.float64 keeps it (for exactness tests; files need float32).
    mean, std: entity-major (J, 4) normalisation. The masks are checked against the hierarchy of `parents`/feet;
    channels and frames are read from the weight shapes.
    """
    sd = {k: (v.detach().cpu().double() if torch.is_tensor(v) else torch.as_tensor(v).double())
          for k, v in state_dict.items()}
    feet = sorted(joint_names.index(n) for n in foot_joints)
    levels = build_hierarchy(parents, feet)
    L = len(levels)
    channels = [int(sd["conv1.conv.weight"].shape[2])] + \
               [int(sd[f"convs.{3 * (l - 1)}.conv.weight"].shape[1]) for l in range(1, L)]
    frames = [int(sd["input.input"].shape[3]) * 2 ** l for l in range(L)]
    meta = mf.make_meta(name=name, joint_names=joint_names, parents=parents, offsets=offsets,
                        offset_unit=offset_unit, fps=fps, foot_joints=foot_joints, channels=channels,
                        frames=frames, mean=mean, std=std, provenance=provenance,
                        latent_dim=int(sd["style.1.weight"].shape[1]), mapping_layers=n_mlp)
    D = meta["latent_dim"]
    masks = expected_masks(levels)
    for mod, aff in masks.items():
        m = sd[f"{mod}.conv.mask"][0, 0, 0, :, :, 0]
        exp = torch.zeros_like(m)
        for a, bs in enumerate(aff):
            exp[a, bs] = 1
        if not torch.equal(m, exp):
            raise ValueError(f"{mod}.conv.mask does not match the skeleton hierarchy")
    out = {}
    for k in range(n_mlp):
        out[f"mapping.{k}.weight"] = sd[f"style.{k + 1}.weight"] * (lr_mlp / math.sqrt(D))
        out[f"mapping.{k}.bias"] = sd[f"style.{k + 1}.bias"] * lr_mlp
    out["const"] = sd["input.input"][0]
    for s in mf.layer_specs(meta):
        p = official_layer_prefix(s.name)
        out[f"{s.name}.modulation.weight"] = sd[f"{p}.conv.modulation.weight"] / math.sqrt(D)
        out[f"{s.name}.modulation.bias"] = sd[f"{p}.conv.modulation.bias"]
        eff = (sd[f"{p}.conv.weight"] * sd[f"{p}.conv.mask"] * sd[f"{p}.conv.scale"])[0]  # (O, C, Ja, Jb, U)
        rows = []
        for (jo, ji) in mf.edges(meta, s):
            a, b = (ji, jo) if s.kind == "up" else (jo, ji)  # up: Ja = coarse (input), Jb = fine (output)
            rows.append(eff[:, :, a, b, :].permute(2, 0, 1))  # (U, O, C)
        out[f"{s.name}.weight"] = torch.stack(rows)
        out[f"{s.name}.bias"] = (sd[f"{p}.bias"].reshape(-1) if s.kind == "to_motion"
                                 else sd[f"{p}.activate.bias"])
    tensors = {k: v.numpy().astype(dtype) for k, v in out.items()}
    probs = mf.check_model(tensors, meta)
    if probs:
        raise ValueError("conversion produced an invalid model: " + "; ".join(probs))
    return tensors, meta
