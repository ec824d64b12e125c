"""Which level of the generator carries the jerk (issue 9's ablation): the motion decomposed by level, against the
held-out real clips restricted to the same temporal band.

The generator's output is a sum of per-level residuals carried to the finest level: `sub_l = r_l + U_l(sub_{l-1})`
with U_l the skip's ×2 temporal upsampling ([1,3,3,1]/4 FIR) and unpooling (MODEL_FORMAT.md §4), so
`output = Σ_l U_{l→L}(r_l)`. For every level l this measures the mean position jerk (m/s³, `evaluate.mean_jerk`) of

- `generated ≤ l`: `U_{l→L}(sub_l)`, the motion made by levels 0..l alone (finer residuals dropped),
- `generated, band`: the generated output low-passed in time to level l's band (as below), and
- `real, band`: the held-out clips low-passed in time to level l's frame rate the generator's way (the
  [1,3,3,1]/4 blur and stride-2 decimation of the encoder/discriminator, `L−1−l` times, then the same ×2 upsampling
  as the skips), so both columns hold the same temporal bandwidth.

It also splits the full-band jerk by position in the clip (whole, interior, the first and last EDGE frames).
The band ratio (generated / real in the same band) says in which octave of the temporal spectrum the excess
jerk lives; `generated ≤ l` says how much of the motion the coarse levels make at all. Positions
come from the rotations through edge FK (`evaluate.decode`, quaternions normalised), so a column is a real motion.

    PYTHONPATH=python python3 -m modi_py.jerk_levels --model assets/default.modi.safetensors --data runs/data \
        --n 256 --json assets/jerk_levels.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def carry_to_finest(meta: dict, sub, level: int):
    """U_{level→L}: a level's to-motion output (B, 4, J_level, T_level) upsampled and unpooled to the finest."""
    import torch
    from . import model_format as mf
    x = sub
    for l in range(level + 1, len(meta["levels"])):
        M = torch.as_tensor(mf.unpool_matrix_np(meta, l), dtype=x.dtype)
        x = torch.einsum("fc,boct->boft", M, mf._upsample_time(x))
    return x


def lowpass_time(x: np.ndarray, times: int) -> np.ndarray:
    """`times` × (blur [1,3,3,1]/8 + stride-2 decimation), then as many ×2 upsamplings with the skips' FIR
    (`u[2t] = ¼ x[t−1] + ¾ x[t]`, `u[2t+1] = ¾ x[t] + ¼ x[t+1]`); edges replicated (not zero) so a clip's ends
    are not pulled towards the mean pose; (..., T) → (..., T)."""
    import torch
    import torch.nn.functional as F
    y = torch.as_tensor(x, dtype=torch.float64)
    T = y.shape[-1]
    k = torch.tensor([1.0, 3.0, 3.0, 1.0], dtype=y.dtype) / 8.0  # sums to 1: constants are kept
    for _ in range(times):
        shape = y.shape
        flat = F.conv1d(F.pad(y.reshape(-1, 1, shape[-1]), (1, 2), mode="replicate"), k.view(1, 1, 4))[..., ::2]
        y = flat.reshape(*shape[:-1], flat.shape[-1])
    for _ in range(times):
        shape = y.shape
        yp = F.pad(y.reshape(-1, 1, shape[-1]), (1, 1), mode="replicate").reshape(*shape[:-1], shape[-1] + 2)
        n = shape[-1]
        even = .25 * yp[..., 0:n] + .75 * yp[..., 1:n + 1]
        odd = .75 * yp[..., 1:n + 1] + .25 * yp[..., 2:n + 2]
        y = torch.stack([even, odd], -1).flatten(-2)
    assert y.shape[-1] == T
    return y.numpy()


#: Frames dropped at each end before measuring jerk: the skips' zero-padded upsampling pulls a coarse level's
#: first and last frames towards the mean pose, an edge effect the finer residuals correct.
EDGE = 8


def analyse(model: Path, data: dict, n: int = 256, seed: int = 0) -> dict:
    import torch
    from . import model_format as mf
    from .evaluate import decode, mean_jerk
    from .rng import z_for_seeds
    tensors, meta = mf.read_model(str(model))
    sk = meta["skeleton"]
    parents = sk["parents"]
    offsets = np.asarray(sk["offsets"]) * (1.0 if sk.get("offset_unit", "cm") == "cm" else 100.0)
    fps = float(sk["fps"])
    mean, std = np.asarray(meta["normalisation"]["mean"]), np.asarray(meta["normalisation"]["std"])
    L = len(meta["levels"])
    z = torch.as_tensor(z_for_seeds(seed, n, int(meta["latent_dim"])))
    per_level = [[] for _ in range(L)]
    with torch.no_grad():
        for i in range(0, n, 64):
            w = mf.mapping(tensors, meta, z[i:i + 64])
            wp = mf.make_wplus(w, psi=1.0, mean_latent=None, n_latent=int(meta["n_latent"]))
            out, subs = mf.forward_gathered(tensors, meta, wp.double())
            for l in range(L):
                per_level[l].append(carry_to_finest(meta, subs[l], l).numpy())
            err = float((carry_to_finest(meta, subs[L - 1], L - 1) - out).abs().max())
            assert err == 0.0, f"the finest level's output is the output ({err})"
    dm, dsd = data["mean"], data["std"]
    held = np.asarray(data["heldout"], dtype=np.float64)
    final = np.concatenate(per_level[L - 1])
    rows = []
    for l in range(L):
        gen = np.concatenate(per_level[l])
        pos_g = decode(gen, mean, std, offsets, parents)
        # the normalisation is affine per (channel, joint) and the low-pass keeps constants, so filtering the
        # normalised clips equals filtering the raw ones
        pos_h = decode(lowpass_time(held, L - 1 - l), dm, dsd, data["offsets"], data["parents"])
        pos_b = decode(lowpass_time(final, L - 1 - l), mean, std, offsets, parents)
        jg, jh, jb = (mean_jerk(p[:, EDGE:-EDGE], fps) for p in (pos_g, pos_h, pos_b))
        rows.append({"level": l, "frames": int(meta["levels"][l]["frames"]), "entities": int(meta["levels"][l]["entities"]),
                     "generated_upto_level_jerk_m_s3": jg, "generated_same_band_jerk_m_s3": jb,
                     "heldout_same_band_jerk_m_s3": jh, "band_ratio": jb / jh})
    # where in the clip: the whole clip, its interior, and the EDGE frames at each end
    pos_f = decode(final, mean, std, offsets, parents)
    pos_r = decode(held, dm, dsd, data["offsets"], data["parents"])
    jerk_g, jerk_r = (np.linalg.norm(np.diff(p, n=3, axis=1) * fps ** 3, axis=-1).mean(axis=(0, 2)) for p in (pos_f, pos_r))
    k = len(jerk_g)  # third differences: frame index i covers frames i..i+3
    inner = slice(EDGE, k - EDGE)
    ends = np.r_[0:EDGE, k - EDGE:k]
    where = {part: {"generated_m_s3": float(jerk_g[ix].mean()), "heldout_m_s3": float(jerk_r[ix].mean()),
                    "ratio": float(jerk_g[ix].mean() / jerk_r[ix].mean())}
             for part, ix in (("whole clip", slice(0, k)), ("interior", inner), (f"first and last {EDGE} frames", ends))}
    return {"model": str(model), "n_generated": n, "n_heldout": int(len(held)), "seed": seed, "edge_frames_dropped": EDGE,
            "levels": rows, "by_position": where}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", type=Path, required=True, help="model file (.modi.safetensors)")
    p.add_argument("--data", type=Path, required=True, help="dataset .npz written by modi_py.dataset")
    p.add_argument("--n", type=int, default=256, help="generated motions (seeds 0..n-1)")
    p.add_argument("--json", type=Path, help="write the table here as JSON (atomically)")
    a = p.parse_args(argv)
    from . import dataset as ds
    from .atomic import write_json
    res = analyse(a.model, ds.load(a.data), a.n)
    print(f"{'level':>5} {'frames':>6} {'entities':>8} {'generated <= level':>19} {'generated, band':>16} "
          f"{'real, band':>11} {'band ratio':>10}   (mean jerk, m/s^3)")
    for r in res["levels"]:
        print(f"{r['level']:>5} {r['frames']:>6} {r['entities']:>8} {r['generated_upto_level_jerk_m_s3']:>19.1f} "
              f"{r['generated_same_band_jerk_m_s3']:>16.1f} {r['heldout_same_band_jerk_m_s3']:>11.1f} {r['band_ratio']:>10.2f}")
    for part, r in res["by_position"].items():
        print(f"{part:>24}: generated {r['generated_m_s3']:.1f}, held-out {r['heldout_m_s3']:.1f}, ratio {r['ratio']:.2f}")
    if a.json:
        write_json(a.json, res, indent=1)


if __name__ == "__main__":
    main()
