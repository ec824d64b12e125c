"""Independent PyTorch re-implementation of the OFFICIAL MoDi generator (spec §3, §5.2), written from the spec.

`OfficialGenerator` holds the official parameters with the official state_dict key names and shapes: dense masked
5-D conv weights `(1, O, C, Ja, Jb, U)` with `mask` and `scale`, `modulation.{weight,bias}`, `activate.bias`,
`blur.kernel`, `upsample.kernel`, `skeleton_unpool.weight`, `style.{1..8}`, `input.input`, `conv1`, `to_xyz1`,
`convs.N`, `to_xyzs.K`. It is initialised like the official code (weights randn, modulation bias 1, EqualLinear
randn/lr_mul, biases 0) and its forward follows the official code path: grouped conv3d with the entity-axis flip and
padding trick (keep convs), grouped transposed conv3d with temporal stride 2 + upfirdn blur pad (1, 1) (up convs),
data demodulation with the unbiased std and no epsilon, fused lrelu, ToXYZ with upfirdn upsample pad (2, 1) and the
L1-normalised skeleton unpool. `fast=True` (or `set_fast`) runs the official `--conv3fast` path instead
(SkeletonAwareFastConvTraits: the same weights as grouped conv2d / conv_transpose2d whose kernel height is the whole
input entity axis), the official code's fastest CPU path and the baseline `modi bench` compares against.

`official_to_modi(state_dict, ...)` converts an official state dict into OUR format (docs/MODEL_FORMAT.md): bakes
`weight·mask·scale`, gathers it on the edges and pre-scales the EqualLinear and modulation weights.

Encoder (spec §4.1-4.2, §5.3, §11): `OfficialEncoder` is the official `Discriminator` class as
`train_encoder.py` builds it (n_inplace_conv = 1, latent_rec_idx 4, a `latent_predictor`), with the official key
names and shapes (dense masked `EqualConv` weights (O, C, Ja, Jb, U) + mask + scale, upfirdn blur kernels, ResBlocks
(main + skip)/sqrt2, EqualLinear predictor); `apply_frame_mask` is the prefix / in-between frame mask of §11;
`official_encoder_to_modi(state_dict, meta)` converts its state dict into OUR `encoder.*` tensors and the
metadata `"encoder"` object (MODEL_FORMAT.md §6).

Discriminator (spec §4.1, MODEL_FORMAT.md §7): `OfficialDiscriminator` is the official `Discriminator` class as the
official `train.py` builds it (n_inplace_conv = 2, no latent predictor; the same key layout and trunk code as
`OfficialEncoder`, both built on `_OfficialDBase`) with the full forward (trunk to level 0, minibatch stddev,
final_conv, final_linear); `official_discriminator_to_modi(state_dict, meta)` converts its state dict into OUR
`discriminator.*` tensors and the metadata `"discriminator"` object (the key/shape/mask/scale/blur checks are
shared with the encoder's converter).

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
           "perturb_", "expected_masks", "OfficialEncoder", "apply_frame_mask", "perturb_encoder_",
           "official_encoder_to_modi", "encoder_official_keys", "OfficialDiscriminator",
           "official_discriminator_to_modi", "discriminator_official_keys"]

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
        self.fast = False  # True: the `--conv3fast` conv2d path (same parameters and math); see OfficialGenerator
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
        if self.fast:
            out = self._forward_fast(x, weight, B)
        else:
            out = self._forward_conv3(x, weight, B)
        if self.demodulate:
            if trace is not None:
                trace[f"{name}.pre_demod"] = out
            out = out / out.std((2, 3), keepdim=True)
        return out

    def _forward_conv3(self, x, weight, B):
        """`--conv3` (SkeletonAwareConv3DTraits): grouped conv3d, the coarse/output entity axis as depth."""
        _, C, J, T = x.shape
        O, Ja, Jb, U = self.out_channel, self.ja, self.jb, self.kernel_size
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
        return out

    def _forward_fast(self, x, weight, B):
        """`--conv3fast` (SkeletonAwareFastConvTraits, the official fastest path): the same dense masked weights as
        a grouped conv2d whose kernel spans every input entity, one output row per (O, Ja) pair (spec §3.0)."""
        _, C, J, T = x.shape
        O, Ja, Jb, U = self.out_channel, self.ja, self.jb, self.kernel_size
        inp = x.reshape(1, B * C, J, T)
        if self.upsample:
            # (B*C, O, Ja=E_in, Jb=E_out, U) -> flip E_in -> (B*C, O*Jb, Ja, U); output height 1
            wt = weight.view(B, O, C, Ja, Jb, U).transpose(1, 2).reshape(B * C, O, Ja, Jb, U)
            wt = wt.flip(2).transpose(2, 3).flatten(1, 2)
            out = F.conv_transpose2d(inp, wt, padding=(Ja - 1, 0), stride=(1, 2), groups=B)  # (1, B*O*Jb, 1, 2T+1)
            out = self.blur(out.view(B, O, Jb, out.shape[-1]))
        else:
            # (B*O, C, Ja, Jb, U) -> (B*O*Ja, C, Jb, U); the kernel height is the whole input entity axis
            wt = weight.transpose(1, 2).flatten(0, 1)
            out = F.conv2d(inp, wt, padding=(0, U // 2), groups=B)  # (1, B*O*Ja, 1, T)
            out = out.view(B, O, Ja, out.shape[-1])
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
                 frames: list = OFFICIAL_FRAMES, style_dim: int = 512, n_mlp: int = 8, lr_mlp: float = 0.01,
                 fast: bool = False):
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
        self.set_fast(fast)

    def set_fast(self, fast: bool) -> "OfficialGenerator":
        """Selects the official conv path of every modulated conv: False = `--conv3` (conv3d), True = `--conv3fast`
        (conv2d over the whole input entity axis). Same parameters and outputs (to float32 rounding)."""
        for m in self.modules():
            if isinstance(m, ModulatedConv):
                m.fast = fast
        return self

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


# ---------------------------------------------------------------------------------------------------------------
# Encoder: the official `Discriminator` class as `train_encoder.py` builds it (spec §4.1, §4.2, §5.3, §11)
# ---------------------------------------------------------------------------------------------------------------

def apply_frame_mask(x, prefix: Optional[int] = None, inbetween: Optional[int] = None):
    """The encoder's frame mask (spec §11), on a normalised motion x (B, C, J, T) -> (B, C, J, T).

    prefix K keeps frames 0..K-1; inbetween K keeps frames 0..K-1 and T-K..T-1; every other frame is set to 0 in
    all channels of all entities (0 = the dataset mean in raw space). With neither, x is returned unchanged.
    K >= 1; a K that covers the whole clip keeps everything.
    """
    if prefix is not None and inbetween is not None:
        raise ValueError("apply_frame_mask: give prefix or inbetween, not both")
    if prefix is None and inbetween is None:
        return x
    k = int(prefix if prefix is not None else inbetween)
    if k < 1:
        raise ValueError(f"apply_frame_mask: K must be >= 1, found {k}")
    T = x.shape[-1]
    keep = torch.zeros(T, dtype=torch.bool, device=x.device)
    keep[:min(k, T)] = True
    if inbetween is not None:
        keep[max(T - k, 0):] = True
    return torch.where(keep, x, torch.zeros_like(x))


class DBlur(nn.Module):
    """Blur before a downsampling conv of D (official `Blur`, no up/down factor): kernel [1,3,3,1]/8 stored as
    (1, 4) under `.kernel`, upfirdn pad (pad0, pad1): (..., T) -> (..., T + pad0 + pad1 - 3)."""

    def __init__(self, pad: tuple):
        super().__init__()
        k = torch.tensor(BLUR)[None, :]
        self.register_buffer("kernel", k / k.sum())
        self.pad = pad

    def forward(self, x):
        return _upfirdn_time(x, self.kernel, 1, self.pad[0], self.pad[1])


class EqualConv(nn.Module):
    """Official skeleton-aware EqualConv of D (no modulation, no demod): weight/mask (O, C, Ja, Jb, U), scale
    (1, 1, Ja, 1, 1) = 1/sqrt(C * |mask row a| * U). Ja = output entities, Jb = input entities; mask[.., a, b, :] = 1
    for b in affectors[a]. Forward: the dense masked conv `y[b,o,a,t] = Σ Ŵ[o,c,a,i,u] x[b,c,i,stride·t+u-pad]`
    as ONE conv2d over the whole (entity, time) plane, x (B, C, Jb, T) -> (B, O, Ja, T')."""

    def __init__(self, in_channel, out_channel, kernel_size, affectors: list, ja: int, jb: int, stride: int = 1,
                 padding: int = None):
        super().__init__()
        self.out_channel, self.ja, self.jb, self.kernel_size, self.stride = out_channel, ja, jb, kernel_size, stride
        self.padding = kernel_size // 2 if padding is None else padding
        self.weight = nn.Parameter(torch.randn(out_channel, in_channel, ja, jb, kernel_size))
        mask = torch.zeros_like(self.weight)
        for a, bs in enumerate(affectors):
            mask[:, :, a, bs, :] = 1
        self.mask = nn.Parameter(mask, requires_grad=False)
        fan_in = mask.sum([1, 3, 4], keepdim=True)[:1]  # (1, 1, Ja, 1, 1)
        self.scale = nn.Parameter(1 / fan_in ** 0.5, requires_grad=False)

    def effective(self):
        """Ŵ = weight · mask · scale, (O, C, Ja, Jb, U)."""
        return self.weight * self.mask * self.scale

    def forward(self, x):
        W = self.effective()
        O, C, Ja, Jb, U = W.shape
        k = W.permute(0, 2, 1, 3, 4).reshape(O * Ja, C, Jb, U)  # output channel o * Ja + a
        y = F.conv2d(x, k.to(x.dtype), stride=(1, self.stride), padding=(0, self.padding))  # (B, O*Ja, 1, T')
        return y.view(x.shape[0], O, Ja, y.shape[-1])


def _d_conv_layer(in_channel, out_channel, kernel_size, affectors, ja, jb, downsample=False, activate=True):
    """Official D `ConvLayer` as an nn.Sequential: [Blur] + EqualConv + [FusedLeakyReLU(bias)], so the keys are
    `.0.weight`/`.1.bias` (keep) or `.0.kernel`/`.1.weight`/`.2.bias` (downsample, blur pad (2,2) for U=3, (1,1)
    for U=1, then a stride-2 valid conv)."""
    layers = []
    if downsample:
        p = (4 - 2) + (kernel_size - 1)
        layers.append(DBlur(((p + 1) // 2, p // 2)))
        layers.append(EqualConv(in_channel, out_channel, kernel_size, affectors, ja, jb, stride=2, padding=0))
    else:
        layers.append(EqualConv(in_channel, out_channel, kernel_size, affectors, ja, jb))
    if activate:
        layers.append(FusedLeakyReLU(out_channel))
    return nn.Sequential(*layers)


class DResBlock(nn.Module):
    """Official D `ResBlock` from level l (fine, J_f entities) to l-1 (coarse, J_c): `convs` = n_inplace keep
    ConvLayers (C_in -> C_in, U=3, neighbours) + a downsampling ConvLayer (C_in -> C_out, U=3, pool_dist_1);
    `skip` = downsampling U=1 conv (pool_dist_0 = the last fine entity of each group), no bias, no activation;
    forward (B, C_in, J_f, T) -> (main + skip)/sqrt(2) (B, C_out, J_c, T/2)."""

    def __init__(self, in_channel, out_channel, fine, n_coarse: int, n_inplace: int = 1):
        super().__init__()
        Jf = fine.entities
        self.n_inplace = n_inplace
        self.convs = nn.Sequential(
            *[_d_conv_layer(in_channel, in_channel, 3, fine.neighbours, Jf, Jf) for _ in range(n_inplace)],
            _d_conv_layer(in_channel, out_channel, 3, fine.pool, n_coarse, Jf, downsample=True))
        self.skip = _d_conv_layer(in_channel, out_channel, 1, [[g[-1]] for g in fine.pool], n_coarse, Jf,
                                  downsample=True, activate=False)

    def forward(self, x, trace: Optional[dict] = None, name: str = ""):
        out = x
        for k in range(self.n_inplace):
            out = self.convs[k](out)
            if trace is not None:
                trace[f"{name}.keep.{k}.output"] = out
        out = self.convs[self.n_inplace](out)
        skip = self.skip(x)
        res = (out + skip) / math.sqrt(2)
        if trace is not None:
            trace[f"{name}.conv.output"] = out
            trace[f"{name}.skip.output"] = skip
            trace[f"{name}.output"] = res
        return res


class LatentPredictor(nn.Module):
    """Official `latent_predictor`: linear1 EqualLinear(in -> hidden, fused lrelu), linear2 EqualLinear(hidden ->
    n_latent * latent), both lr_mul 1."""

    def __init__(self, in_dim: int, hidden: int, out_dim: int):
        super().__init__()
        self.linear1 = EqualLinear(in_dim, hidden, activation="fused_lrelu")
        self.linear2 = EqualLinear(hidden, out_dim)

    def forward(self, x, trace: Optional[dict] = None):
        h = self.linear1(x)
        if trace is not None:
            trace["predictor.0.output"] = h
        return self.linear2(h)


class _OfficialDBase(nn.Module):
    """The parts of the official `Discriminator` class shared by the encoder and the discriminator, built in the
    official order (so that seeded initialisations are the official ones): `convs.0` (U=1 ConvLayer 4 -> C[L-1] at
    level L-1), `convs.N` (N = 1..L-1) the ResBlock from level L-N to L-N-1 with `n_inplace_conv` keep convs,
    `final_conv` (level 0, C[0]+1 -> C[0]) and `final_linear` (C[0]·J[0]·T[0] -> C[0], fused lrelu; C[0] -> 1).

    parents, feet: the finest skeleton; channels, frames: per level coarse -> fine."""

    def __init__(self, parents: list, feet: list, channels: list, frames: list, n_inplace_conv: int):
        super().__init__()
        self.levels = build_hierarchy(parents, feet)
        L = len(self.levels)
        if len(channels) != L or len(frames) != L:
            raise ValueError(f"skeleton gives {L} levels; channels {len(channels)}, frames {len(frames)}")
        self.channels, self.frames = list(channels), list(frames)
        self.n_inplace_conv = n_inplace_conv
        J = [lv.entities for lv in self.levels]
        C = self.channels
        self.convs = nn.ModuleList([_d_conv_layer(4, C[-1], 1, [[j] for j in range(J[-1])], J[-1], J[-1])])
        for l in range(L - 1, 0, -1):
            self.convs.append(DResBlock(C[l], C[l - 1], self.levels[l], J[l - 1], n_inplace_conv))
        self.final_conv = _d_conv_layer(C[0] + 1, C[0], 3, self.levels[0].neighbours, J[0], J[0])
        self.final_linear = nn.Sequential(EqualLinear(C[0] * J[0] * frames[0], C[0], activation="fused_lrelu"),
                                          EqualLinear(C[0], 1))

    def _trunk(self, x, n_convs: int, trace: Optional[dict] = None):
        """convs.0 .. convs.{n_convs-1} on x (B, 4, J_L, T_L): the features at level L - n_convs, traced under OUR
        names (from_motion.output, down.{l}.keep.{k}.output, down.{l}.conv/skip.output, down.{l}.output)."""
        L = len(self.levels)
        out = self.convs[0](x)
        if trace is not None:
            trace["from_motion.output"] = out
        for n in range(1, n_convs):
            out = self.convs[n](out, trace, f"down.{L - n}")
        return out


class OfficialEncoder(_OfficialDBase):
    """The official `Discriminator` class as `train_encoder.py` builds it (spec §4.2): n_inplace_conv = 1,
    `latent_rec_idx` (default 4) and `n_latent_predict` = n_latent, with the official key names and shapes:

    `convs.0.{0.weight,0.mask,0.scale,1.bias}` (U=1 ConvLayer 4 -> C[L-1] at level L-1); `convs.N` (N = 1..L-1) the
    ResBlock from level L-N to L-N-1 (`convs.N.convs.0.*` keep, `convs.N.convs.1.0.kernel` blur,
    `convs.N.convs.1.1.*` down conv, `convs.N.convs.1.2.bias`, `convs.N.skip.0.kernel`, `convs.N.skip.1.*`);
    `final_conv.{0.*,1.bias}` (level 0, C[0]+1 -> C[0]); `final_linear.{0,1}.{weight,bias}`;
    `latent_predictor.linear{1,2}.{weight,bias}`.

    parents, feet: the finest skeleton; channels, frames: per level coarse -> fine (channels may differ from G's);
    latent: W row size D; n_latent: W+ rows; hidden: linear1 width (official 7168 = n_latent * latent).
    forward(x (B, 4, J_L, T_L) normalised) -> W+ (B, n_latent, latent). Only convs.0..latent_rec_idx-1 and the
    predictor affect W+; the tail (the last ResBlocks, minibatch stddev, final_conv, final_linear) is built (its
    parameters are in the state dict, as in the official file) but not computed. Initialised like the official code
    (randn weights, zero biases); `perturb_encoder_` gives the biases random values.
    """

    def __init__(self, parents: list, feet: list, channels: list = OFFICIAL_CHANNELS,
                 frames: list = OFFICIAL_FRAMES, latent: int = 512, n_latent: Optional[int] = None,
                 latent_rec_idx: int = 4, hidden: Optional[int] = None, n_inplace_conv: int = 1):
        super().__init__(parents, feet, channels, frames, n_inplace_conv)
        L = len(self.levels)
        if not 1 <= latent_rec_idx <= L:
            raise ValueError(f"latent_rec_idx must be in [1, {L}], found {latent_rec_idx}")
        self.latent = latent
        self.n_latent = n_latent if n_latent is not None else mf.n_latent_for_levels(L)
        self.hidden = hidden if hidden is not None else self.n_latent * latent
        self.latent_rec_idx = latent_rec_idx
        self.stop_level = L - latent_rec_idx
        J = [lv.entities for lv in self.levels]
        C = self.channels
        S = self.stop_level
        self.latent_predictor = LatentPredictor(C[S] * J[S] * frames[S], self.hidden, self.n_latent * latent)

    def forward(self, x, trace: Optional[dict] = None):
        """x (B, 4, J_L, T_L) (already masked, see `apply_frame_mask`) -> W+ (B, n_latent, latent). trace: optional
        dict of intermediates under OUR names (MODEL_FORMAT.md §6): from_motion.output, down.{l}.keep.{k}.output,
        down.{l}.conv.output, down.{l}.skip.output, down.{l}.output, flat, predictor.0.output."""
        out = self._trunk(x, self.latent_rec_idx, trace)
        flat = out.reshape(out.shape[0], -1)  # (C, J, T) row-major
        if trace is not None:
            trace["flat"] = flat
        return self.latent_predictor(flat, trace).view(x.shape[0], self.n_latent, self.latent)

    def encode(self, x, prefix: Optional[int] = None, inbetween: Optional[int] = None, trace=None):
        """W+ of a motion under the frame mask of spec §11: forward(apply_frame_mask(x, prefix, inbetween))."""
        return self(apply_frame_mask(x, prefix, inbetween), trace)


def perturb_encoder_(model: nn.Module, seed: int, bias_scale: float = 0.3) -> nn.Module:
    """Give every bias of an encoder random values N(0, bias_scale²) (goldens and tests exercise them), in place."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith("bias"):
                p.copy_(bias_scale * torch.randn(p.shape, generator=g))
    return model


class OfficialDiscriminator(_OfficialDBase):
    """The official `Discriminator` class as the official `train.py` builds it (spec §4.1): n_inplace_conv = 2, no
    latent predictor, with the official key names and shapes (`convs.0.*`, `convs.N.convs.K.*` (K < 2 keep,
    K = 2 the blur + down conv), `convs.N.skip.*`, `final_conv.*`, `final_linear.*`, as `OfficialEncoder`).

    forward(x (B, 4, J_L, T_L) normalised) -> logits (B, 1), the FULL official path: the trunk down to level 0, the
    minibatch stddev exactly as rosinality's StyleGAN2 / MoDi (`group = min(B, 4)`; `out.view(group, -1, 1, C, J,
    T)`; `sqrt(var(0, unbiased=False) + 1e-8)`; `mean([2, 3, 4], keepdim).squeeze(2)`; `repeat(group, 1, J, T)`;
    `cat([out, stddev], 1)`), final_conv, flatten (C, J, T), final_linear. B must be a multiple of min(B, 4) (the
    official `view` fails otherwise). Initialised like the official code (randn weights, zero biases);
    `perturb_encoder_` gives the biases random values."""

    def __init__(self, parents: list, feet: list, channels: list = OFFICIAL_CHANNELS,
                 frames: list = OFFICIAL_FRAMES, n_inplace_conv: int = 2, stddev_group: int = 4):
        super().__init__(parents, feet, channels, frames, n_inplace_conv)
        self.stddev_group, self.stddev_feat = stddev_group, 1

    def forward(self, x, trace: Optional[dict] = None):
        """x (B, 4, J_L, T_L) -> logits (B, 1). trace: optional dict of intermediates under OUR names
        (MODEL_FORMAT.md §7, see `model_format.discriminate_gathered`): input, from_motion.output,
        down.{l}.{keep.{k},conv,skip}.output, down.{l}.output, stddev.output, final_conv.output, flat,
        final_linear.0.output, logits."""
        if trace is not None:
            trace["input"] = x
        out = self._trunk(x, len(self.levels), trace)
        batch, channel, height, width = out.shape
        group = min(batch, self.stddev_group)
        stddev = out.view(group, -1, self.stddev_feat, channel // self.stddev_feat, height, width)
        stddev = torch.sqrt(stddev.var(0, unbiased=False) + 1e-8)
        stddev = stddev.mean([2, 3, 4], keepdim=True).squeeze(2)
        stddev = stddev.repeat(group, 1, height, width)
        out = torch.cat([out, stddev], 1)
        if trace is not None:
            trace["stddev.output"] = out
        out = self.final_conv(out)
        if trace is not None:
            trace["final_conv.output"] = out
        out = out.view(batch, -1)
        if trace is not None:
            trace["flat"] = out
        h = self.final_linear[0](out)
        if trace is not None:
            trace["final_linear.0.output"] = h
        logits = self.final_linear[1](h)
        if trace is not None:
            trace["logits"] = logits
        return logits


def discriminator_official_keys(levels: list, channels: list, frames: list, n_inplace: int) -> dict:
    """Official discriminator key -> (shape, entity mask affectors or None): every key `OfficialDiscriminator
    .state_dict()` holds (the trunk, final_conv, final_linear) for this hierarchy and these sizes."""
    L = len(levels)
    J = [lv.entities for lv in levels]
    C = list(channels)
    out = {}

    def conv(prefix, O, Ci, aff, ja, jb, U):
        out[f"{prefix}.weight"] = ((O, Ci, ja, jb, U), aff)
        out[f"{prefix}.mask"] = ((O, Ci, ja, jb, U), aff)
        out[f"{prefix}.scale"] = ((1, 1, ja, 1, 1), aff)

    conv("convs.0.0", C[-1], 4, [[j] for j in range(J[-1])], J[-1], J[-1], 1)
    out["convs.0.1.bias"] = ((C[-1],), None)
    for n, l in enumerate(range(L - 1, 0, -1), start=1):
        for k in range(n_inplace):
            conv(f"convs.{n}.convs.{k}.0", C[l], C[l], levels[l].neighbours, J[l], J[l], 3)
            out[f"convs.{n}.convs.{k}.1.bias"] = ((C[l],), None)
        out[f"convs.{n}.convs.{n_inplace}.0.kernel"] = ((1, 4), None)
        conv(f"convs.{n}.convs.{n_inplace}.1", C[l - 1], C[l], levels[l].pool, J[l - 1], J[l], 3)
        out[f"convs.{n}.convs.{n_inplace}.2.bias"] = ((C[l - 1],), None)
        out[f"convs.{n}.skip.0.kernel"] = ((1, 4), None)
        conv(f"convs.{n}.skip.1", C[l - 1], C[l], [[g[-1]] for g in levels[l].pool], J[l - 1], J[l], 1)
    conv("final_conv.0", C[0], C[0] + 1, levels[0].neighbours, J[0], J[0], 3)
    out["final_conv.1.bias"] = ((C[0],), None)
    out["final_linear.0.weight"] = ((C[0], C[0] * J[0] * frames[0]), None)
    out["final_linear.0.bias"] = ((C[0],), None)
    out["final_linear.1.weight"] = ((1, C[0]), None)
    out["final_linear.1.bias"] = ((1,), None)
    return out


def encoder_official_keys(levels: list, channels: list, frames: list, n_inplace: int, hidden: int,
                          n_latent: int, latent: int, stop_level: int) -> dict:
    """Official encoder key -> (shape, entity mask affectors or None): every key `OfficialEncoder.state_dict()`
    holds, for this hierarchy and these sizes (used to verify a converted state dict): the discriminator's keys
    (`discriminator_official_keys`) plus the latent predictor."""
    J = [lv.entities for lv in levels]
    C = list(channels)
    out = discriminator_official_keys(levels, channels, frames, n_inplace)
    S = stop_level
    out["latent_predictor.linear1.weight"] = ((hidden, C[S] * J[S] * frames[S]), None)
    out["latent_predictor.linear1.bias"] = ((hidden,), None)
    out["latent_predictor.linear2.weight"] = ((n_latent * latent, hidden), None)
    out["latent_predictor.linear2.bias"] = ((n_latent * latent,), None)
    return out


def _official_d_state(state_dict: dict) -> dict:
    """A state dict as float64 CPU tensors (the conversions are computed in float64)."""
    return {k: (v.detach().cpu().double() if torch.is_tensor(v) else torch.as_tensor(v).double())
            for k, v in state_dict.items()}


def _meta_levels(meta: dict) -> list:
    """The pooling hierarchy of a model's metadata (recomputed from its skeleton and feet)."""
    return build_hierarchy(meta["skeleton"]["parents"],
                           [meta["skeleton"]["joint_names"].index(n) for n in meta["skeleton"]["foot_joints"]])


def _official_d_structure(sd: dict, L: int, what: str) -> tuple:
    """(n_inplace, channels) of an official D-class state dict, read from the weight names and shapes: keep convs
    per block = the index of convs.1's blur kernel, C[L-1] from convs.0.0.weight, C[l-1] from each block's down
    conv. Raises ValueError naming the missing key."""
    if "convs.0.0.weight" not in sd:
        raise ValueError(f"{what} state dict: key 'convs.0.0.weight' missing")
    n_inplace = next((k for k in range(8) if f"convs.1.convs.{k}.0.kernel" in sd), None)
    if n_inplace is None:
        raise ValueError(f"{what} state dict: no blur kernel 'convs.1.convs.K.0.kernel' for K < 8")
    C = [0] * L
    C[-1] = int(sd["convs.0.0.weight"].shape[0])
    for n, l in enumerate(range(L - 1, 0, -1), start=1):
        k = f"convs.{n}.convs.{n_inplace}.1.weight"
        if k not in sd:
            raise ValueError(f"{what} state dict: key '{k}' missing")
        C[l - 1] = int(sd[k].shape[0])
    return n_inplace, C


def _check_official_d_state(sd: dict, exp: dict, what: str) -> None:
    """Every key and shape of `sd` against `exp` (key -> (shape, affectors)): nothing missing, nothing extra; every
    blur kernel = [1,3,3,1]/8, every mask = the hierarchy's entity mask, every scale = 1/sqrt(C · |mask row| · U);
    all values finite. Raises ValueError naming the key, expected vs found."""
    probs = [f"'{k}' missing (expected shape {shp})" for k, (shp, _) in exp.items() if k not in sd]
    probs += [f"'{k}' expected shape {shp}, found {tuple(sd[k].shape)}" for k, (shp, _) in exp.items()
              if k in sd and tuple(sd[k].shape) != shp]
    probs += [f"'{k}' unexpected" for k in sd if k not in exp]
    if probs:
        raise ValueError(f"{what} state dict: " + "; ".join(probs))
    blur = torch.tensor(BLUR, dtype=torch.float64) / 8
    for k, (shp, aff) in exp.items():
        if k.endswith(".kernel") and not torch.allclose(sd[k].reshape(-1), blur, atol=1e-6):
            raise ValueError(f"{k}: expected {blur.tolist()}, found {sd[k].reshape(-1).tolist()}")
        if k.endswith(".mask"):
            m = torch.zeros(shp[2], shp[3], dtype=torch.float64)
            for a, bs in enumerate(aff):
                m[a, bs] = 1
            if not torch.equal(sd[k], m[None, None, :, :, None].expand(shp)):
                raise ValueError(f"{k} does not match the skeleton hierarchy (expected entity mask "
                                 f"{m.int().tolist()})")
            fan = shp[1] * m.sum(1) * shp[4]
            sc = sd[k[:-len("mask")] + "scale"].reshape(-1)
            if not torch.allclose(sc, 1 / fan.sqrt(), rtol=1e-5, atol=0):
                raise ValueError(f"{k[:-len('mask')]}scale: expected 1/sqrt(C * |mask row| * U) = "
                                 f"{(1 / fan.sqrt()).tolist()}, found {sc.tolist()}")
    bad = [k for k, v in sd.items() if not torch.isfinite(v).all()]
    if bad:
        raise ValueError(f"{what} state dict: non-finite values in {bad}")


def _gathered_official(sd: dict, prefix: str, edge_list: list):
    """Effective official conv weight `{prefix}.weight · mask · scale` (O, C, Ja, Jb, U) gathered on the edges
    [(a, b) = (output entity, input entity)] -> (E, U, O, C)."""
    eff = sd[f"{prefix}.weight"] * sd[f"{prefix}.mask"] * sd[f"{prefix}.scale"]
    return torch.stack([eff[:, :, a, b, :].permute(2, 0, 1) for a, b in edge_list])


def _official_trunk_to_modi(sd: dict, levels: list, n_inplace: int, stop_level: int, prefix: str) -> dict:
    """Our `{prefix}.from_motion` and `{prefix}.down.{l}.*` tensors (§6/§7 layout) for the ResBlocks from level
    L-1 down to stop_level+1 of a checked official state dict (float64 torch tensors)."""
    L = len(levels)
    J = [lv.entities for lv in levels]
    out = {f"{prefix}.from_motion.weight": _gathered_official(sd, "convs.0.0", [(j, j) for j in range(J[-1])]),
           f"{prefix}.from_motion.bias": sd["convs.0.1.bias"]}
    for n, l in enumerate(range(L - 1, stop_level, -1), start=1):
        lv = levels[l]
        for k in range(n_inplace):
            out[f"{prefix}.down.{l}.keep.{k}.weight"] = _gathered_official(
                sd, f"convs.{n}.convs.{k}.0", [(j, i) for j, nb in enumerate(lv.neighbours) for i in nb])
            out[f"{prefix}.down.{l}.keep.{k}.bias"] = sd[f"convs.{n}.convs.{k}.1.bias"]
        out[f"{prefix}.down.{l}.conv.weight"] = _gathered_official(
            sd, f"convs.{n}.convs.{n_inplace}.1", [(c, f) for c, g in enumerate(lv.pool) for f in g])
        out[f"{prefix}.down.{l}.conv.bias"] = sd[f"convs.{n}.convs.{n_inplace}.2.bias"]
        out[f"{prefix}.down.{l}.skip.weight"] = _gathered_official(
            sd, f"convs.{n}.skip.1", [(c, g[-1]) for c, g in enumerate(lv.pool)])
    return out


def official_encoder_to_modi(state_dict: dict, meta: dict, *, latent_rec_idx: Optional[int] = None,
                             training: Optional[dict] = None, dtype=np.float32) -> tuple:
    """Convert an official encoder state dict (`train_encoder.py`'s 'e') into OUR `encoder.*` tensors and the
    metadata `"encoder"` object (MODEL_FORMAT.md §6), for the generator described by `meta` (its levels, frames,
    latent_dim and n_latent). Returns (tensors: name -> np array of `dtype`, encoder meta dict).

    The structure is read from the WEIGHT NAMES and SHAPES (not from the checkpoint's args, whose n_inplace_conv
    is the generator's 2): keep convs per block = index of the block's blur kernel, channels from the conv weights,
    hidden from linear1, stop level from linear1's input size (or `latent_rec_idx` when given; it must agree).
    Every key and shape is checked (nothing missing, nothing extra), and every mask, scale and blur kernel against
    the hierarchy. Raises ValueError naming the key, expected vs found.
    """
    sd = _official_d_state(state_dict)
    levels = _meta_levels(meta)
    L = len(levels)
    J = [lv.entities for lv in levels]
    frames = [int(lv["frames"]) for lv in meta["levels"]]
    D, n_latent = int(meta["latent_dim"]), int(meta["n_latent"])
    need = ["convs.0.0.weight", "latent_predictor.linear1.weight", "latent_predictor.linear2.weight"]
    for k in need:
        if k not in sd:
            hint = (" (this looks like a discriminator: ResBlocks with 2 keep convs and no latent_predictor; use "
                    "official_discriminator_to_modi)"
                    if k.startswith("latent_predictor") and "convs.1.convs.2.0.kernel" in sd else "")
            raise ValueError(f"encoder state dict: key '{k}' missing{hint}")
    n_inplace, C = _official_d_structure(sd, L, "encoder")
    hidden, in_dim = (int(v) for v in sd["latent_predictor.linear1.weight"].shape)
    fits = [s for s in range(L) if C[s] * J[s] * frames[s] == in_dim]
    if latent_rec_idx is not None:
        S = L - int(latent_rec_idx)
        if S not in fits:
            raise ValueError(f"latent_predictor.linear1.weight: input size {in_dim}, but latent_rec_idx "
                             f"{latent_rec_idx} stops at level {S} with C*J*T = "
                             f"{C[S] * J[S] * frames[S] if 0 <= S < L else 'n/a'}")
    elif len(fits) != 1:
        raise ValueError(f"latent_predictor.linear1.weight: input size {in_dim} matches levels {fits}; "
                         "give latent_rec_idx")
    else:
        S = fits[0]
    exp = encoder_official_keys(levels, C, frames, n_inplace, hidden, n_latent, D, S)
    _check_official_d_state(sd, exp, "encoder")
    out = _official_trunk_to_modi(sd, levels, n_inplace, S, "encoder")
    out["encoder.predictor.0.weight"] = sd["latent_predictor.linear1.weight"] / math.sqrt(in_dim)
    out["encoder.predictor.0.bias"] = sd["latent_predictor.linear1.bias"]
    out["encoder.predictor.1.weight"] = sd["latent_predictor.linear2.weight"] / math.sqrt(hidden)
    out["encoder.predictor.1.bias"] = sd["latent_predictor.linear2.bias"]
    enc_meta = mf.make_encoder_meta(channels=C, stop_level=S, keep_convs=n_inplace, hidden=hidden,
                                    n_latent=n_latent, training=training)
    return {k: v.numpy().astype(dtype) for k, v in out.items()}, enc_meta


def official_discriminator_to_modi(state_dict: dict, meta: dict, training: Optional[dict] = None,
                                   dtype=np.float32, stddev_group: int = 4) -> tuple:
    """Convert an official discriminator state dict (the official train.py checkpoint's 'd') into OUR
    `discriminator.*` tensors and the metadata `"discriminator"` object (MODEL_FORMAT.md §7), for the generator
    described by `meta` (its levels and frames). Returns (tensors: name -> np array of `dtype` (float32 unless
    given), discriminator meta dict).

    The structure is read from the WEIGHT NAMES and SHAPES: keep convs per block = the index of the block's blur
    kernel, channels from the conv weights. Every key and shape is checked (nothing missing, nothing extra), and
    every mask, scale and blur kernel against the hierarchy. Raises ValueError naming the key, expected vs found
    (with a hint when given an encoder state dict). stddev_group: the official 4 (not stored in a state dict).
    """
    sd = _official_d_state(state_dict)
    if any(k.startswith("latent_predictor.") for k in sd):
        raise ValueError("discriminator state dict: unexpected keys 'latent_predictor.*' (this looks like an "
                         "encoder state dict, train_encoder.py's 'e'; use official_encoder_to_modi)")
    levels = _meta_levels(meta)
    L = len(levels)
    frames = [int(lv["frames"]) for lv in meta["levels"]]
    n_inplace, C = _official_d_structure(sd, L, "discriminator")
    exp = discriminator_official_keys(levels, C, frames, n_inplace)
    _check_official_d_state(sd, exp, "discriminator")
    out = _official_trunk_to_modi(sd, levels, n_inplace, 0, "discriminator")
    lv0 = levels[0]
    out["discriminator.final_conv.weight"] = _gathered_official(
        sd, "final_conv.0", [(j, i) for j, nb in enumerate(lv0.neighbours) for i in nb])
    out["discriminator.final_conv.bias"] = sd["final_conv.1.bias"]
    for k in (0, 1):
        w = sd[f"final_linear.{k}.weight"]
        out[f"discriminator.final_linear.{k}.weight"] = w / math.sqrt(w.shape[1])
        out[f"discriminator.final_linear.{k}.bias"] = sd[f"final_linear.{k}.bias"]
    d_meta = mf.make_discriminator_meta(channels=C, keep_convs=n_inplace, stddev_group=stddev_group,
                                        training=training)
    return {k: v.numpy().astype(dtype) for k, v in out.items()}, d_meta
