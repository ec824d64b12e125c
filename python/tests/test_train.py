"""Tests of the gathered networks, the trainer (smoke run, exact resume) and the export.

Oracles:
- `model_format.forward_gathered` (written independently from docs/MODEL_FORMAT.md by the reference side) on the
  exported tensors vs our training Generator (float64: <= 1e-10 relative; float32 G_ema export: <= 1e-4 abs);
- a dense masked implementation of the D convs written here from spec §4.1 (dense (O, C, Ja, Jb, U) weight
  with the official mask/scale), vs the gathered D layers (float64, <= 1e-10);
- resume: the parameters after k more steps from a saved checkpoint equal those of the uninterrupted run exactly.
Synthetic data keeps the test self-contained (< 1 min on 2 cores).
"""
from __future__ import annotations

import copy
import math
import os
import random

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from modi_py import model_format as mf
from modi_py.hierarchy import BANDAI_FEET, BANDAI_NAMES, BANDAI_PARENTS, build_hierarchy
from modi_py.nets import Discriminator, EdgeConv, Generator, decode_positions, edge_fk_torch
from modi_py.train import Trainer, default_config, export, load_checkpoint

LEVELS = build_hierarchy(BANDAI_PARENTS, BANDAI_FEET)
FRAMES = [4, 8, 16, 32, 64]
TINY = [16, 8, 8, 8, 8]


def synthetic_data(n: int = 12, seed: int = 0) -> dict:
    """A dataset dict like modi_py.dataset.load(): random unit quaternions near a rest pose, smooth root motion,
    0/1 contacts; normalised with its own statistics."""
    rng = np.random.default_rng(seed)
    J = len(BANDAI_NAMES)
    raw = np.zeros((n, 4, J + 3, 64))
    q = np.concatenate([np.ones((n, 1, J, 64)), 0.2 * rng.normal(size=(n, 3, J, 64))], 1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    raw[:, :, :J] = q
    raw[:, :3, J] = rng.normal(size=(n, 3, 64)) * [[1.0], [0.1], [1.0]]
    raw[:, 0, J + 1:] = rng.random((n, 2, 64)) < 0.6
    mean = raw.mean(axis=(0, 3)).T
    std = np.maximum(raw.std(axis=(0, 3)).T, 1e-9)
    mean[-2:], std[-2:] = 0, 1
    x = ((raw - mean.T[None, :, :, None]) / std.T[None, :, :, None]).astype(np.float32)
    offsets = rng.normal(size=(J, 3)) * 10
    offsets[0] = 0
    return {"train": x, "mean": mean, "std": std, "offsets": offsets, "names": list(BANDAI_NAMES),
            "parents": list(BANDAI_PARENTS), "fps": 30.0}


def tiny_config(batch: int = 4) -> dict:
    cfg = default_config()
    cfg.update(channels=TINY, batch=batch)
    return cfg


def meta_for(channels, mean=None, std=None) -> dict:
    J = LEVELS[-1].entities
    return mf.make_meta(name="test", joint_names=BANDAI_NAMES, parents=BANDAI_PARENTS, offsets=np.zeros((19, 3)),
                        offset_unit="cm", fps=30, foot_joints=["Foot_L", "Foot_R"], channels=channels, frames=FRAMES,
                        mean=np.zeros((J, 4)) if mean is None else mean, std=np.ones((J, 4)) if std is None else std,
                        provenance={})


def test_generator_equals_forward_gathered_float64():
    """Training G (random init, style mixing) vs forward_gathered on the exported tensors, float64."""
    torch.manual_seed(0)
    G = Generator(LEVELS, [32, 16, 16, 8, 8], FRAMES).double()
    meta = meta_for([32, 16, 16, 8, 8])
    t = G.export_tensors(torch.float64)
    t32 = G.export_tensors()
    assert mf.check_model({k: v.numpy() for k, v in t32.items()}, meta) == []
    z = [torch.randn(3, 512, dtype=torch.float64), torch.randn(3, 512, dtype=torch.float64)]
    with torch.no_grad():
        x, wp = G(z, inject_index=5, return_latents=True)
        y, _ = mf.forward_gathered(t, meta, wp)
        w_ref = mf.mapping(t, meta, z[0])
    rel = ((x - y).abs().max() / x.abs().max()).item()
    assert rel < 1e-10, rel
    assert torch.allclose(w_ref, wp[:, 0], atol=1e-10)
    assert x.shape == (3, 4, 22, 64)


def _dense_conv_ref(conv: EdgeConv, x: torch.Tensor, J_out: int) -> torch.Tensor:
    """Dense masked official-style conv (spec §3.2/§4.1) built from the gathered edges: weight Wd (O, C, Ja, Jb, U)
    with Wd[o, c, j_out, i_in, u] = gathered[e, u, o, c]. x (B, C, J_in, T) -> (B, O, J_out, T')."""
    W = conv.effective_weight()
    E, U, O, C = W.shape
    J_in = x.shape[2]
    Wd = torch.zeros(O, C, J_out, J_in, U, dtype=x.dtype)
    for e in range(E):
        Wd[:, :, conv.out_idx[e], conv.in_idx[e], :] += W[e].permute(1, 2, 0)
    B, _, _, T = x.shape
    if conv.kind == "keep":
        p = U // 2
        xp = torch.nn.functional.pad(x, (p, p))
        return sum(torch.einsum("ocji,bcit->bojt", Wd[..., u], xp[..., u:u + T]) for u in range(U))
    if conv.kind == "down":
        pad = 2 if U == 3 else 1
        k = torch.tensor([1., 3., 3., 1.], dtype=x.dtype) / 8
        xp = torch.nn.functional.pad(x, (pad, pad))
        L = T + 2 * pad - 3
        xb = sum(k[i] * xp[..., i:i + L] for i in range(4))
        To = T // 2
        out = torch.zeros(B, O, J_out, To, dtype=x.dtype)
        for t in range(To):
            for u in range(U):
                out[..., t] += torch.einsum("ocji,bci->boj", Wd[..., u], xb[..., 2 * t + u])
        return out
    raise ValueError(conv.kind)


def test_discriminator_convs_equal_dense_masked_reference():
    """Every D conv (keep U=1/U=3, down U=3 with pool_dist_1, skip U=1 with pool_dist_0) equals a dense masked conv;
    the minibatch-stddev + final layers run and D is finite."""
    torch.manual_seed(1)
    D = Discriminator(LEVELS, [32, 16, 16, 8, 8], FRAMES).double()
    B = 4
    x = torch.randn(B, 4, 22, 64, dtype=torch.float64)
    got = D.first.conv(x.transpose(1, 2)).transpose(1, 2)
    ref = _dense_conv_ref(D.first.conv, x, 22)
    assert (got - ref).abs().max() < 1e-10
    L = len(LEVELS)
    for k, blk in enumerate(D.blocks):
        l = L - 1 - k
        C = blk.keeps[0].conv.c_in
        h = torch.randn(B, C, LEVELS[l].entities, FRAMES[l], dtype=torch.float64)
        for conv, J_out in ((blk.keeps[0].conv, LEVELS[l].entities), (blk.down.conv, LEVELS[l - 1].entities),
                            (blk.skip.conv, LEVELS[l - 1].entities)):
            got = conv(h.transpose(1, 2)).transpose(1, 2)
            ref = _dense_conv_ref(conv, h, J_out)
            assert got.shape == ref.shape and (got - ref).abs().max() < 1e-10, (k, conv.kind)
    # official scale: the skip (U=1, pool_dist_0) uses 1/sqrt(C) and one fine entity per coarse entity
    sk = D.blocks[0].skip.conv
    assert sk.weight.shape[0] == LEVELS[-2].entities
    assert torch.allclose(sk.scale, torch.full_like(sk.scale, 1 / math.sqrt(sk.c_in)))
    out = D(x)
    assert out.shape == (B, 1) and torch.isfinite(out).all()


def test_edge_fk_torch_hand_case():
    """Root rotated 90 deg about Y at (1,2,3); child offset (10,0,0) -> (1,2,-7); grandchild with a local 90 deg
    about Z on the child edge and offset (0,5,0) -> rotated by Ry(90) Rz(90)."""
    s = math.sqrt(0.5)
    q = torch.tensor([[s, 0, s, 0], [1, 0, 0, 0], [s, 0, 0, s]], dtype=torch.float64)[None, :, None]  # (1,3,1,4)
    root = torch.tensor([[[1.0, 2.0, 3.0]]], dtype=torch.float64)
    off = torch.tensor([[0, 0, 0], [10.0, 0, 0], [0, 5.0, 0]], dtype=torch.float64)
    p = edge_fk_torch(q, root, off, [-1, 0, 1])[0, :, 0]
    assert torch.allclose(p[1], torch.tensor([1.0, 2.0, -7.0], dtype=torch.float64), atol=1e-12)
    # R2 = Ry(90) Rz(90): (0,5,0) -Rz-> (-5,0,0) -Ry-> (0,0,5)
    assert torch.allclose(p[2], torch.tensor([1.0, 2.0, -2.0], dtype=torch.float64), atol=1e-12)


def test_trainer_smoke_resume_and_export(tmp_path):
    """A few iterations (with R1 at step 0/16 and path length at 0/4): finite losses; checkpoint at step 3, two more
    steps == resumed two steps (bit-exact); export loads and matches G_ema <= 1e-4."""
    torch.set_num_threads(2)
    data = synthetic_data()
    tr = Trainer(tiny_config(), data)
    logs = [tr.step() for _ in range(5)]
    for lg in logs:
        for k, v in lg.items():
            assert math.isfinite(v), (k, v)
    assert "r1" in logs[0] and "path" in logs[0] and "path" in logs[4]
    ck = tmp_path / "ck.pt"
    tr.save(ck)
    a = [tr.step() for _ in range(2)]
    tr2 = Trainer(tiny_config(), data)
    tr2.load_state_dict(load_checkpoint(ck))
    b = [tr2.step() for _ in range(2)]
    assert a == b
    for m1, m2 in ((tr.G, tr2.G), (tr.D, tr2.D), (tr.G_ema, tr2.G_ema)):
        for (n, p1), p2 in zip(m1.state_dict().items(), m2.state_dict().values()):
            assert torch.equal(p1, p2), n
    for o1, o2 in ((tr.g_optim, tr2.g_optim), (tr.d_optim, tr2.d_optim)):
        s1, s2 = o1.state_dict()["state"], o2.state_dict()["state"]
        for k in s1:
            assert torch.equal(s1[k]["exp_avg_sq"], s2[k]["exp_avg_sq"])
    # export G_ema -> our format -> forward_gathered
    out = tmp_path / "m.modi.safetensors"
    export(tr.state_dict(), out)
    tensors, meta = mf.read_model(str(out))
    assert mf.check_model(tensors, meta) == []
    assert meta["provenance"]["iterations"] == 7 and "CC BY-NC 4.0" in meta["provenance"]["licence"]
    assert np.allclose(np.array(meta["normalisation"]["std"]), data["std"])
    z = torch.randn(3, 512)
    with torch.no_grad():
        x, wp = tr.G_ema([z], return_latents=True)
        y, _ = mf.forward_gathered(tensors, meta, mf.make_wplus(mf.mapping(tensors, meta, z)))
    err = (x - y).abs().max().item()
    assert err < 1e-4, err
    # slim checkpoint (no G_ema) + the exported model resumes to the same next steps (G_ema rebuilt <= 1e-6 rel.)
    from modi_py.train import slim_checkpoint
    full = tr.state_dict()
    ema_before = copy.deepcopy(tr.G_ema.state_dict())
    torch.save(slim_checkpoint(full, str(out)), tmp_path / "slim.pt")
    c = [tr.step() for _ in range(2)]
    tr3 = Trainer(tiny_config(), data)  # (the RNG is global: load after tr has run)
    tr3.load_state_dict(load_checkpoint(tmp_path / "slim.pt"))
    for (n, p1), p3 in zip(ema_before.items(), tr3.G_ema.state_dict().values()):
        assert torch.allclose(p1, p3, rtol=1e-6, atol=1e-7), n
    d = [tr3.step() for _ in range(2)]
    assert c == d  # G, D, optimisers and RNG are exact; only G_ema carries the rounding


def test_foot_loss_uses_unnormalised_fk():
    """Contact-consistency loss equals mean(sigmoid(12(c-0.5))[1:] * |foot step|) computed independently with
    the full edge-FK in cm."""
    data = synthetic_data(4)
    tr = Trainer(tiny_config(), data)
    x = torch.as_tensor(data["train"][:4])
    fc, enc = tr.foot_losses(x)
    m, s, o = (torch.as_tensor(np.asarray(data[k]), dtype=torch.float32) for k in ("mean", "std", "offsets"))
    pos = decode_positions(x, m, s, o, data["parents"])[:, [15, 18]]
    v = (pos[:, :, 1:] - pos[:, :, :-1]).norm(dim=-1)
    c = torch.sigmoid(12 * (x[:, 0, [20, 21]] - 0.5))
    assert torch.allclose(fc, (c[..., 1:] * v).mean(), rtol=1e-5)
    assert torch.allclose(enc, -torch.log(c).mean(), rtol=1e-5)


def test_evaluation_metrics_hand_cases():
    """Metric definitions on hand-made motions: a cubic trajectory has jerk exactly 6 m/s^3; a planted foot never
    skates, a foot gliding at 1 m/s on the ground always does; identical feature sets give precision = recall =
    coverage = 1 and far-apart sets 0; diversity of two clips 1 m apart everywhere is 1 m."""
    from modi_py import evaluate as ev
    fps = 30.0
    t = np.arange(64) / fps
    pos = np.zeros((1, 64, 2, 3))
    pos[0, :, 0, 0] = t ** 3
    assert abs(ev.mean_jerk(pos[:, :, :1], fps) - 6.0) < 1e-6
    assert np.allclose(ev.jerk_by_joint(pos, fps), [6.0, 0.0], atol=1e-6)  # joint 1 stands still
    planted = np.zeros((1, 64, 2, 3))
    planted[0, :, 1, 1] = 1.0  # joint 1 high above the foot joint 0
    assert ev.foot_skating(planted, [0], fps) == 0.0
    glide = planted.copy()
    glide[0, :, 0, 0] = t * 1.0  # 1 m/s > 0.30 m/s threshold, on the ground
    assert ev.foot_skating(glide, [0], fps) == 1.0
    rng = np.random.default_rng(0)
    a = rng.normal(size=(40, 8))
    m = ev.knn_metrics(a, a.copy())
    assert m == {"precision": 1.0, "recall": 1.0, "coverage": 1.0}
    m = ev.knn_metrics(a, a + 100.0)
    assert m == {"precision": 0.0, "recall": 0.0, "coverage": 0.0}
    two = np.zeros((2, 4, 3, 3))
    two[1, :, :, 1] = 1.0  # shifted 1 m up (y is not root-aligned)
    assert abs(ev.diversity(two) - 1.0) < 1e-12


def test_evaluate_end_to_end_on_synthetic(tmp_path):
    """evaluate() on an exported untrained model and synthetic data: all metrics finite, shapes as documented."""
    from modi_py import evaluate as ev
    data = synthetic_data(10)
    data["heldout"] = data["train"][:6]
    tr = Trainer(tiny_config(), data)
    out = tmp_path / "m.modi.safetensors"
    export(tr.state_dict(), out)
    res, pos = ev.evaluate(out, data, n=8, seed=3, n_ref=5)
    assert pos.shape == (8, 64, 19, 3)
    for col in ("generated", "train_subset_reference"):
        for k in ("foot_skating_ratio", "mean_jerk_m_s3", "diversity_m", "precision", "recall", "coverage"):
            assert math.isfinite(res[col][k]), (col, k)
    assert "| foot skating ratio" in ev.format_table(res)
    ev.contact_sheet(pos, data["parents"], tmp_path / "sheet.png", "test")
    assert (tmp_path / "sheet.png").stat().st_size > 1000


def test_log8_quantiser_bound_and_zeros():
    """quantise_log8 -> dequantise_log8: zeros stay zero, every positive value within the stated relative bound
    2^(range/508) - 1 (here 34 octaves: 4.75 %), the extremes exactly representable up to float32."""
    from modi_py.train import dequantise_log8, quantise_log8
    g = torch.Generator().manual_seed(0)
    v = torch.exp2(-14 - 34 * torch.rand(5000, generator=g, dtype=torch.float64))
    v[:7] = 0
    q = quantise_log8(v)
    assert q["codes"].dtype == torch.uint8 and q["codes"].shape == v.shape
    back = dequantise_log8(q).double()
    assert torch.equal(back[:7], torch.zeros(7, dtype=torch.float64))
    rel = ((back[7:] - v[7:]).abs() / v[7:]).max().item()
    bound = 2 ** ((q["log2_hi"] - q["log2_lo"]) / 508) - 1
    print(f"log8 max relative error {rel:.4f} (bound {bound:.4f})")
    assert rel <= bound * (1 + 1e-6) + 1e-7 and bound < 0.0476
    with pytest.raises(ValueError):
        quantise_log8(torch.tensor([1.0, -1.0]))


def test_compact_checkpoint_resume_is_close_to_exact(tmp_path):
    """The committed (compact) checkpoint: no G_ema, no history (read back from the CSV written beside it), 8-bit
    Adam moments. Resumed 3 steps, G's and D's updates since the checkpoint differ from those of the exactly resumed
    run by < 5 % (norm over all parameters; Adam's step scales as 1/sqrt(v), so the <= 4.8 % error in v moves each
    step by <= 2.4 %), and the file is much smaller than the full checkpoint."""
    from modi_py.train import export, load_checkpoint, write_slim
    torch.set_num_threads(2)
    data = synthetic_data()
    tr = Trainer(tiny_config(), data)
    for _ in range(5):
        tr.history.append(tr.step())
    full = tr.state_dict()
    tr.save(tmp_path / "full.pt")
    export(full, tmp_path / "m.modi.safetensors")
    write_slim(full, str(tmp_path / "m.modi.safetensors"), tmp_path / "c" / "checkpoint.pt")
    ck = load_checkpoint(tmp_path / "c" / "checkpoint.pt")
    assert "G_ema" not in ck and "history" not in ck
    sizes = {p: os.path.getsize(tmp_path / p) for p in ("full.pt", "c/checkpoint.pt")}
    assert sizes["c/checkpoint.pt"] < 0.55 * sizes["full.pt"], sizes
    runs = []
    for path in ("full.pt", "c/checkpoint.pt"):
        t = Trainer(tiny_config(), data)
        t.load_state_dict(load_checkpoint(tmp_path / path))
        assert t.history == tr.history
        for _ in range(3):
            t.step()
        runs.append(t)
    for net in ("G", "D"):
        p0 = torch.cat([v.flatten() for v in full[net].values()])
        pe, pc = (torch.cat([v.flatten() for v in getattr(t, net).state_dict().values()]) for t in runs)
        rel = ((pc - pe).norm() / (pe - p0).norm()).item()
        print(f"{net}: compact vs exact resume, 3 steps: |update difference| / |update| = {rel:.4f}")
        assert 0 < rel < 0.05, (net, rel)


def test_evaluate_psi_zero_collapses_to_the_mean_motion(tmp_path):
    """Truncation psi = 0 maps every seed onto the mean latent: all generated motions are identical; psi = 1 keeps
    them apart; the mean latent is the float64 mean of 4096 mapped project-RNG z from MEAN_LATENT_SEED."""
    from modi_py import evaluate as ev
    from modi_py.rng import z_for_seeds
    data = synthetic_data(4)
    tr = Trainer(tiny_config(), data)
    out = tmp_path / "m.modi.safetensors"
    export(tr.state_dict(), out)
    tensors, meta = mf.read_model(str(out))
    x0 = ev.generate(tensors, meta, 3, 5, psi=0.0)
    assert np.abs(x0 - x0[:1]).max() < 1e-5 * np.abs(x0).max()
    x1 = ev.generate(tensors, meta, 3, 5, psi=1.0)
    assert np.abs(x1 - x1[:1]).max() > 1e-3 * np.abs(x1).max()
    z = torch.as_tensor(z_for_seeds(ev.MEAN_LATENT_SEED, 4096, 512)).double()
    t64 = {k: torch.as_tensor(v).double() for k, v in tensors.items()}
    ref = mf.mapping(t64, meta, z).mean(0)
    assert (ev.truncation_mean(tensors, meta).double() - ref).abs().max() < 1e-5 * ref.abs().max()


def test_committed_checkpoint_resumes_with_the_default_model():
    """training/checkpoint.pt is the compact checkpoint of assets/default.modi.safetensors: < 20 MiB, same iteration,
    its loss log covers every step, and a Trainer restores from it with G_ema rebuilt from the model file (which
    re-exports to the same tensors within float32 rounding)."""
    from modi_py.train import load_checkpoint
    repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    ck_path = os.path.join(repo, "training", "checkpoint.pt")
    model = os.path.join(repo, "assets", "default.modi.safetensors")
    assert os.path.getsize(ck_path) < 20 * 2 ** 20
    ck = load_checkpoint(ck_path)
    assert "G_ema" not in ck and "history" not in ck
    tensors, meta = mf.read_model(model)
    assert meta["provenance"]["iterations"] == ck["step"]
    d = ck["data"]
    data = {**d, "train": np.zeros((4, 4, len(d["mean"]), 64), np.float32)}
    cwd = os.getcwd()
    os.chdir(repo)  # the checkpoint names the model file and the CSV relative to the repository root
    try:
        torch.set_num_threads(2)
        tr = Trainer(ck["config"], data)
        tr.load_state_dict(ck)
    finally:
        os.chdir(cwd)
    assert tr.step_i == ck["step"] and len(tr.history) == ck["step"]
    again = tr.G_ema.export_tensors()
    worst = max((again[k] - torch.as_tensor(v)).abs().max().item() / max(1e-12, float(np.abs(v).max()))
                for k, v in tensors.items() if not k.startswith("encoder."))  # the encoder is not G_ema's
    print(f"G_ema rebuilt from the model file re-exports within {worst:.2g} relative")
    assert worst < 1e-6


def test_discriminator_split_call_equals_separate_calls():
    """D(cat([a, b]), stddev_splits=2) (the fast D step) equals D(a), D(b): outputs and parameter gradients."""
    torch.manual_seed(3)
    D = Discriminator(LEVELS, TINY, FRAMES)
    a, b = torch.randn(4, 4, 22, 64), torch.randn(4, 4, 22, 64)
    sep = torch.cat([D(a), D(b)])
    g_sep = torch.autograd.grad(F.softplus(sep).sum(), list(D.parameters()))
    one = D(torch.cat([a, b]), stddev_splits=2)
    g_one = torch.autograd.grad(F.softplus(one).sum(), list(D.parameters()))
    err_out = ((one - sep).abs().max() / sep.abs().max()).item()
    err_grad = max(((x - y).abs().max() / y.abs().max()).item() for x, y in zip(g_one, g_sep))
    print(f"\nsplit D call: output rel err {err_out:.1e}, gradient rel err {err_grad:.1e}")
    assert err_out <= 1e-5 and err_grad <= 1e-5
    with pytest.raises(ValueError, match="equal parts"):
        D(torch.randn(5, 4, 22, 64), stddev_splits=2)


def test_fast_step_equals_legacy_step():
    """The fast step computes the legacy step's iteration.
    (1) fused Adam and the EMA lerp on identical gradients: equal to 1e-5 of the update scale + 2 float32 ulps of
    the parameter (one rounding of the update, one of the parameter);
    (2) one whole iteration with R1 and path length from the same state and RNG: every loss to float32 rounding, and
    the parameter updates of G, D and G_ema to 2e-3 of the update scale + 2 ulps (the G step runs on D after its
    update, which fused Adam rounds differently by an ulp, and Adam divides the gradient by sqrt(v), so such
    differences grow; measured 6.6e-4)."""
    cfg, data = tiny_config(4), synthetic_data(12)
    legacy = Trainer(cfg, data, fast=False)
    for _ in range(3):  # Adam second moments away from zero, so an update is a smooth function of the gradient
        legacy.step()
    fast = Trainer(cfg, data, fast=True)
    fast.load_state_dict(legacy.state_dict())
    assert fast.fast and all(g["fused"] for g in fast.g_optim.param_groups + fast.d_optim.param_groups)
    assert not any(g["fused"] for g in legacy.g_optim.param_groups)
    eps = torch.finfo(torch.float32).eps

    def worst_ratio(nets_a, nets_b, before, rel):
        worst = 0.0
        for a_net, b_net, b0 in zip(nets_a, nets_b, before):
            pa, pb = list(a_net.parameters()), list(b_net.parameters())
            scale = max((a - b).abs().max().item() for a, b in zip(pa, b0))
            assert scale > 0
            for a, b in zip(pa, pb):
                bound = 2 * eps * a.detach().abs() + rel * scale
                worst = max(worst, ((a - b).abs() / bound).max().item())
        return worst

    # (1) optimiser and EMA alone, on the same gradients
    a, b = copy.deepcopy(legacy), copy.deepcopy(fast)
    before = [[p.detach().clone() for p in a.G.parameters()], [p.detach().clone() for p in a.D.parameters()]]
    gen = torch.Generator().manual_seed(5)
    for pa, pb in zip(list(a.G.parameters()) + list(a.D.parameters()), list(b.G.parameters()) + list(b.D.parameters())):
        pa.grad = torch.randn(pa.shape, generator=gen)
        pb.grad = pa.grad.clone()
    for tr in (a, b):
        tr.g_optim.step()
        tr.d_optim.step()
    opt_worst = worst_ratio([a.G, a.D], [b.G, b.D], before, 1e-5)
    ema_before = [[p.detach().clone() for p in a.G_ema.parameters()]]
    a.accumulate()
    b.accumulate()
    ema_worst = worst_ratio([a.G_ema], [b.G_ema], ema_before, 1e-5)

    # (2) one whole iteration
    legacy.step_i = fast.step_i = 16  # an iteration with both R1 (every 16) and path length (every 4)

    def one_step(tr):
        torch.manual_seed(1)
        random.seed(1)
        np.random.seed(1)
        before = [[p.detach().clone() for p in getattr(tr, n).parameters()] for n in ("G", "D", "G_ema")]
        return tr.step(), before

    log_l, before_l = one_step(legacy)
    log_f, _ = one_step(fast)
    assert set(log_l) == set(log_f) and {"r1", "path"} <= set(log_l)
    loss_err = max(abs(log_l[k] - log_f[k]) / max(abs(log_l[k]), 1e-6) for k in log_l if k != "step")
    step_worst = worst_ratio([legacy.G, legacy.D, legacy.G_ema], [fast.G, fast.D, fast.G_ema], before_l, 2e-3)
    print(f"\nfast vs legacy: Adam {opt_worst:.2f}, EMA {ema_worst:.2f} of their bound; iteration: loss rel err "
          f"{loss_err:.1e}, updates {step_worst:.2f} of their bound")
    assert opt_worst <= 1.0 and ema_worst <= 1.0
    assert loss_err <= 1e-5
    assert step_worst <= 1.0
