"""The level decomposition behind `modi_py.jerk_levels` (issue 9's jerk ablation): carrying every level's residual
to the finest level and summing gives the generator's output exactly, and the band-limiting low-pass keeps
constant signals (so filtering normalised clips equals filtering raw ones) while removing the top octave."""

from pathlib import Path

import numpy as np
import torch

from modi_py import model_format as mf
from modi_py.jerk_levels import carry_to_finest, lowpass_time

GOLDEN = Path(__file__).resolve().parents[2] / "tests" / "golden"


def test_residuals_carried_to_the_finest_level_sum_to_the_output():
    tensors, meta = mf.read_model(str(GOLDEN / "model_small.safetensors"))
    g = torch.Generator().manual_seed(3)
    wp = torch.randn(2, int(meta["n_latent"]), int(meta["latent_dim"]), generator=g, dtype=torch.float64)
    out, subs = mf.forward_gathered(tensors, meta, wp)
    L = len(subs)
    total = carry_to_finest(meta, subs[0], 0)
    for l in range(1, L):
        # r_l = sub_l − U_l(sub_{l−1}), the level's own to-motion residual
        M = torch.as_tensor(mf.unpool_matrix_np(meta, l), dtype=wp.dtype)
        residual = subs[l] - torch.einsum("fc,boct->boft", M, mf._upsample_time(subs[l - 1]))
        total = total + carry_to_finest(meta, residual, l)
    err = float((total - out).abs().max())
    print(f"sum of carried residuals vs output: max abs {err:.2e} over |x| <= {float(out.abs().max()):.1f}")
    assert err < 1e-9
    assert float((carry_to_finest(meta, subs[-1], L - 1) - out).abs().max()) == 0.0


def test_lowpass_keeps_constants_and_removes_the_top_octave():
    T = 64
    const = np.full((2, 3, T), 1.7)
    for times in range(4):
        assert np.allclose(lowpass_time(const, times), 1.7, atol=1e-12), times
    t = np.arange(T)
    nyquist = np.cos(np.pi * t)  # period 2 frames: the top of the band
    slow = np.cos(2 * np.pi * t / 32)  # period 32 frames
    y_fast, y_slow = lowpass_time(nyquist, 1), lowpass_time(slow, 1)
    inner = slice(8, T - 8)
    print(f"one band down: Nyquist amplitude {np.abs(y_fast[inner]).max():.3f}, 32-frame period {np.abs(y_slow[inner]).max():.3f}")
    assert np.abs(y_fast[inner]).max() < 1e-12  # [1,3,3,1] has a zero at Nyquist
    assert np.abs(y_slow[inner]).max() > 0.85
