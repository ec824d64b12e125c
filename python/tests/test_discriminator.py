"""Tests of the model file's discriminator section (docs/MODEL_FORMAT.md §7): the official-layout reference, the
converter, our format's forward, the trainer's D export, `export_model --discriminator --encoder-from`, and the
discriminator goldens.

Oracles (each pair written independently):
- `reference.OfficialDiscriminator` (dense masked 5-D weights with the official keys, conv2d over the whole entity
  plane, upfirdn blur, rosinality's minibatch-stddev code) vs `model_format.discriminate_gathered` (edge by edge
  on the gathered tensors of §7) on the converted state dict: float64, <= 1e-9 relative, logits and every trace
  entry;
- `nets.Discriminator` (grouped conv1d on the edges, the trainer's network) vs `discriminate_gathered` on its
  export: float64, <= 1e-9 relative;
- the minibatch-stddev channel vs NumPy loops over the §7 formula (<= 1e-12) and one value worked out by hand;
- the committed goldens (float64 official-layout values stored as float32) vs `discriminate_gathered` in float32
  on the float32 files: <= 1e-5 relative.
The measured errors are printed (pytest -s).
"""

import json
import os

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from modi_py import hierarchy as H  # noqa: E402
from modi_py import make_goldens as MG  # noqa: E402
from modi_py import model_format as mf  # noqa: E402
from modi_py import nets  # noqa: E402
from modi_py import reference as R  # noqa: E402

FRAMES = MG.FRAMES


def rel(a, b) -> float:
    """max |a - b| / max(max |b|, 1)."""
    a, b = torch.as_tensor(a).detach().double(), torch.as_tensor(b).detach().double()
    return float((a - b).abs().max() / max(float(b.abs().max()), 1.0))


def _x(meta, B, seed=0, dtype=torch.float64):
    lv = meta["levels"][-1]
    return torch.randn(B, 4, lv["entities"], lv["frames"], dtype=torch.float64,
                       generator=torch.Generator().manual_seed(seed)).to(dtype)


def _perturb(module, seed, scale=0.3):
    """Random biases N(0, scale²) (the trainer initialises them to 0, which would hide bias bugs)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for n, p in module.named_parameters():
            if n.endswith("bias"):
                p.copy_(scale * torch.randn(p.shape, generator=g, dtype=torch.float64).to(p.dtype))
    return module


@pytest.fixture(scope="module")
def bandai():
    """The Bandai tiny generator + the golden's random official discriminator (float64) and its float64 conversion."""
    d64, tensors, meta = MG.build_discriminator_case(MG.DISC_BANDAI_TINY)
    _, t64, m64 = MG.build_discriminator_case(MG.DISC_BANDAI_TINY, dtype=np.float64)
    _, t_gen, m_gen = MG.build_case(MG.BANDAI_TINY)
    return {"d64": d64, "tensors": tensors, "meta": meta, "t64": t64, "m64": m64, "t_gen": t_gen, "m_gen": m_gen}


# ---------------------------------------------------------------------------------------------------------------
# minibatch stddev
# ---------------------------------------------------------------------------------------------------------------

def _stddev_numpy(h: np.ndarray, group: int) -> np.ndarray:
    """§7 by loops: sample b's channel = mean over (c, j, t) of sqrt(biased var over its G group members + 1e-8),
    members b' = g·M + (b mod M)."""
    B = h.shape[0]
    G = min(B, group)
    M = B // G
    s = np.zeros(B)
    for b in range(B):
        m = b % M
        members = [g * M + m for g in range(G)]
        acc, n = 0.0, 0
        for c in range(h.shape[1]):
            for j in range(h.shape[2]):
                for t in range(h.shape[3]):
                    v = [h[i, c, j, t] for i in members]
                    mu = sum(v) / G
                    acc += np.sqrt(sum((a - mu) ** 2 for a in v) / G + 1e-8)
                    n += 1
        s[b] = acc / n
    return s


def test_minibatch_stddev_by_hand():
    """The stddev channel of our format, of nets.Discriminator and of the official code vs NumPy loops over the
    formula (<= 1e-12 abs), and one value worked out by hand."""
    rs = np.random.RandomState(0)
    for B, group in ((8, 4), (8, 8), (3, 4), (4, 2), (1, 4)):
        h = rs.randn(B, 3, 2, 5) * (1 + np.arange(B))[:, None, None, None]  # samples of different spread
        exp = _stddev_numpy(h, group)
        ours = mf.minibatch_stddev(torch.from_numpy(h), group)
        assert ours.shape == (B, 4, 2, 5)
        assert torch.equal(ours[:, :3], torch.from_numpy(h))
        assert float((ours[:, 3] - torch.from_numpy(exp)[:, None, None]).abs().max()) <= 1e-12, (B, group)
        D = nets.Discriminator(H.build_hierarchy(H.BANDAI_PARENTS, H.BANDAI_FEET), [4, 4, 4, 4, 4], FRAMES,
                               stddev_group=group)
        s_nets = D._stddev(torch.from_numpy(h).transpose(1, 2))  # nets' entity-major layout (B, J, 1, T)
        assert float((s_nets[:, :, 0] - torch.from_numpy(exp)[:, None, None]).abs().max()) <= 1e-12
    # B = 8, G = 4: samples {0, 2, 4, 6} and {1, 3, 5, 7} form the two groups (b mod 2), not {0..3} and {4..7}
    h = np.zeros((8, 1, 1, 1))
    h[[0, 2, 4, 6], 0, 0, 0] = [0.0, 2.0, 0.0, 2.0]  # biased std 1
    h[[1, 3, 5, 7], 0, 0, 0] = [5.0, 5.0, 5.0, 5.0]  # std 0
    s = mf.minibatch_stddev(torch.from_numpy(h), 4)[:, 1, 0, 0].numpy()
    assert np.allclose(s, [np.sqrt(1 + 1e-8), 1e-4] * 4, rtol=0, atol=1e-15)
    # B = 2, one group: elements (1, 3) and (3, 7): variances 1 and 4, channel (sqrt(1 + 1e-8) + sqrt(4 + 1e-8)) / 2
    h = np.array([[[[1.0, 3.0]]], [[[3.0, 7.0]]]])
    s = mf.minibatch_stddev(torch.from_numpy(h), 4)[:, 1].numpy()
    assert np.allclose(s, (np.sqrt(1 + 1e-8) + np.sqrt(4 + 1e-8)) / 2, rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="batch 6 is not a multiple of the group G = min"):
        mf.minibatch_stddev(torch.zeros(6, 2, 1, 1), 4)


# ---------------------------------------------------------------------------------------------------------------
# official layout vs our format
# ---------------------------------------------------------------------------------------------------------------

def test_official_discriminator_keys_and_shapes():
    """The published configuration's key layout (spec §4.1, §5.3): n_inplace_conv = 2, no latent predictor."""
    d = R.OfficialDiscriminator(H.JASPER_PARENTS, H.JASPER_FEET)
    sd = d.state_dict()
    assert sd["convs.0.0.weight"].shape == (32, 4, 23, 23, 1)
    assert sd["convs.1.convs.1.0.weight"].shape == (32, 32, 23, 23, 3)  # the second keep conv
    assert sd["convs.1.convs.2.0.kernel"].shape == (1, 4)
    assert sd["convs.1.convs.2.1.weight"].shape == (64, 32, 12, 23, 3)
    assert sd["final_conv.0.weight"].shape == (256, 257, 4, 4, 3)
    assert sd["final_linear.0.weight"].shape == (256, 4096) and sd["final_linear.1.weight"].shape == (1, 256)
    assert not any(k.startswith("latent_predictor") for k in sd)
    exp = R.discriminator_official_keys(d.levels, d.channels, d.frames, 2)
    assert set(sd) == set(exp) and all(tuple(sd[k].shape) == shp for k, (shp, _) in exp.items())
    # the project's independent official-state generator (official_ckpt) has the same keys and shapes
    from modi_py import official_ckpt as oc
    sd2 = oc.discriminator_state(H.JASPER_PARENTS, H.JASPER_FEET, R.OFFICIAL_CHANNELS, R.OFFICIAL_FRAMES)
    assert {k: tuple(v.shape) for k, v in sd2.items()} == {k: tuple(v.shape) for k, v in sd.items()}


@pytest.mark.parametrize("case", ["bandai", "jasper"])
def test_official_equals_gathered_float64(bandai, case):
    """official_discriminator_to_modi + discriminate_gathered == OfficialDiscriminator.forward, float64,
    B = 8 (two stddev groups) and 3 (G = 3), logits and every trace entry <= 1e-9 relative."""
    if case == "bandai":
        d64, t, m = bandai["d64"], bandai["t64"], bandai["m64"]
    else:
        torch.manual_seed(3)
        d64 = R.perturb_encoder_(R.OfficialDiscriminator(H.JASPER_PARENTS, H.JASPER_FEET, [16, 8, 8, 6, 4]),
                                 4).double()
        _, t_gen, m_gen = MG.build_case(MG.SMALL_FOR_ENCODER)
        t, dm = R.official_discriminator_to_modi(d64.state_dict(), m_gen, dtype=np.float64)
        assert dm["channels"] == [16, 8, 8, 6, 4] and dm["keep_convs"] == 2 and dm["stddev_group"] == 4
        t, m = mf.with_discriminator(t_gen, m_gen, t, dm)
    errs = {}
    with torch.no_grad():
        for B in (8, 3):
            x = _x(m, B, seed=B)
            tr_o, tr_g = {}, {}
            a = d64(x, trace=tr_o)
            b = mf.discriminate_gathered(t, m, x, trace=tr_g)
            assert a.shape == b.shape == (B, 1)
            assert set(tr_o) == set(tr_g)
            errs[f"B={B}"] = rel(b, a)
            errs[f"B={B} trace"] = max(rel(tr_g[k], tr_o[k]) for k in tr_o)
    print(f"\n{case}: OfficialDiscriminator vs discriminate_gathered (float64), relative: {errs}")
    assert max(errs.values()) <= 1e-9


def test_trace_names_and_shapes(bandai):
    m = bandai["meta"]
    x = _x(m, 8)
    tr = {}
    with torch.no_grad():
        mf.discriminate_gathered(bandai["t64"], bandai["m64"], x, trace=tr)
    C = m["discriminator"]["channels"]
    J = [lv["entities"] for lv in m["levels"]]
    T = [lv["frames"] for lv in m["levels"]]
    exp = {"input": (8, 4, J[4], T[4]), "from_motion.output": (8, C[4], J[4], T[4]),
           "stddev.output": (8, C[0] + 1, J[0], T[0]), "final_conv.output": (8, C[0], J[0], T[0]),
           "flat": (8, C[0] * J[0] * T[0]), "final_linear.0.output": (8, C[0]), "logits": (8, 1)}
    for l in (4, 3, 2, 1):
        exp.update({f"down.{l}.keep.{k}.output": (8, C[l], J[l], T[l]) for k in (0, 1)})
        exp.update({f"down.{l}.{k}.output": (8, C[l - 1], J[l - 1], T[l - 1]) for k in ("conv", "skip")})
        exp[f"down.{l}.output"] = (8, C[l - 1], J[l - 1], T[l - 1])
    assert {k: tuple(v.shape) for k, v in tr.items()} == exp
    assert torch.equal(tr["stddev.output"][:, :C[0]], tr["down.1.output"])
    assert torch.equal(tr["flat"], tr["final_conv.output"].reshape(8, -1))


def test_batch_must_be_a_multiple_of_the_group(bandai):
    t, m = bandai["tensors"], bandai["meta"]
    for B in (6, 5, 10):
        with pytest.raises(ValueError, match=f"batch {B} is not a multiple of the minibatch-stddev group"):
            mf.discriminate_gathered(t, m, _x(m, B, dtype=torch.float32))
        with pytest.raises(RuntimeError):  # the official view fails the same way
            bandai["d64"](_x(m, B))
    for B in (1, 2, 3, 4, 8, 12):  # G = B for B < 4
        assert mf.discriminate_gathered(t, m, _x(m, B, dtype=torch.float32)).shape == (B, 1)
    with pytest.raises(ValueError, match=r"x must be \(B, 4, 22, 64\)"):
        mf.discriminate_gathered(t, m, torch.zeros(4, 4, 22, 32))
    with pytest.raises(ValueError, match="no discriminator section"):
        mf.discriminate_gathered(bandai["t_gen"], bandai["m_gen"], _x(m, 4))


def test_converter_checks_structure(bandai):
    sd = bandai["d64"].state_dict()
    meta = bandai["m_gen"]
    for mutate, msg in [
        (lambda d: d.pop("convs.2.convs.1.1.bias"), "'convs.2.convs.1.1.bias' missing (expected shape (4,))"),
        (lambda d: d.__setitem__("final_linear.0.bias", torch.zeros(3)),
         "'final_linear.0.bias' expected shape (8,), found (3,)"),
        (lambda d: d.__setitem__("extra.weight", torch.zeros(1)), "'extra.weight' unexpected"),
        (lambda d: d["convs.3.convs.2.1.mask"].__setitem__((Ellipsis, 0, 4, slice(None)), 1.0),
         "convs.3.convs.2.1.mask does not match the skeleton hierarchy"),
        (lambda d: d["final_conv.0.scale"].mul_(2), "final_conv.0.scale: expected 1/sqrt"),
        (lambda d: d["convs.4.skip.0.kernel"].mul_(2), "convs.4.skip.0.kernel: expected"),
        (lambda d: d["convs.1.convs.0.0.weight"].__setitem__((0, 0, 0, 0, 0), float("inf")),
         "non-finite values in ['convs.1.convs.0.0.weight']"),
        (lambda d: d.pop("convs.2.convs.2.1.weight"), "key 'convs.2.convs.2.1.weight' missing"),
    ]:
        d = {k: v.clone() for k, v in sd.items()}
        mutate(d)
        with pytest.raises(ValueError, match=msg.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")
                           .replace("]", r"\]")):
            R.official_discriminator_to_modi(d, meta)
    e = R.OfficialEncoder(H.BANDAI_PARENTS, H.BANDAI_FEET, [8, 4, 4, 4, 2], latent=64, hidden=8)
    with pytest.raises(ValueError, match="looks like an encoder state dict"):
        R.official_discriminator_to_modi(e.state_dict(), meta)
    with pytest.raises(ValueError, match="looks like a discriminator.*official_discriminator_to_modi"):
        R.official_encoder_to_modi(sd, meta)
    # one keep conv per block is read from the weights too
    torch.manual_seed(7)
    d1 = R.perturb_encoder_(R.OfficialDiscriminator(H.BANDAI_PARENTS, H.BANDAI_FEET, [6, 4, 4, 4, 2],
                                                    n_inplace_conv=1), 8).double()
    t1, m1 = R.official_discriminator_to_modi(d1.state_dict(), meta, dtype=np.float64)
    assert m1["keep_convs"] == 1 and m1["channels"] == [6, 4, 4, 4, 2]
    t1, m1 = mf.with_discriminator(bandai["t_gen"], meta, t1, m1)
    x = _x(m1, 4)
    with torch.no_grad():
        err = rel(mf.discriminate_gathered(t1, m1, x), d1(x))
    print(f"\n1 keep conv per block: relative error {err:.1e}")
    assert err <= 1e-9


# ---------------------------------------------------------------------------------------------------------------
# nets.Discriminator
# ---------------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("keep_convs,group", [(2, 4), (1, 2)])
def test_nets_discriminator_equals_gathered(bandai, keep_convs, group):
    """The trainer's D vs discriminate_gathered on its export, float64, random weights and biases, B = 1, 3, 4, 8:
    <= 1e-9 relative; load_export_tensors round trip; stddev_splits = separate calls."""
    lv = H.build_hierarchy(H.BANDAI_PARENTS, H.BANDAI_FEET)
    torch.manual_seed(11)
    D = _perturb(nets.Discriminator(lv, [8, 4, 4, 6, 2], FRAMES, n_inplace=keep_convs, stddev_group=group)
                 .double(), 12)
    t = {k: v.numpy() for k, v in D.export_tensors(torch.float64).items()}
    assert set(t) == set(mf.discriminator_tensor_shapes({**bandai["m_gen"], "discriminator": D.meta_section()}))
    t, m = mf.with_discriminator(bandai["t_gen"], bandai["m_gen"], t, D.meta_section({"iterations": 3}))
    assert m["discriminator"] == {"channels": [8, 4, 4, 6, 2], "keep_convs": keep_convs, "stddev_group": group,
                                  "training": {"iterations": 3, "notes": ""}}
    errs = {}
    with torch.no_grad():
        for B in (1, 3, 4, 8):
            if B % min(B, group):
                continue
            x = _x(m, B, seed=B)
            errs[f"B={B}"] = rel(D(x), mf.discriminate_gathered(t, m, x))
        x = _x(m, 8, seed=1)
        both = D(x, stddev_splits=2)
        errs["splits"] = rel(both, torch.cat([mf.discriminate_gathered(t, m, x[:4]),
                                              mf.discriminate_gathered(t, m, x[4:])]))
        D2 = nets.Discriminator.from_meta(m, lv).double()
        D2.load_export_tensors(t)
        errs["reloaded"] = rel(D2(x), D(x))
        assert all(torch.allclose(p, q, rtol=1e-12, atol=0) for p, q in zip(D.parameters(), D2.parameters()))
    print(f"\nnets.Discriminator (keep {keep_convs}, G {group}) vs discriminate_gathered float64: {errs}")
    assert max(errs.values()) <= 1e-9
    # the official discriminator converted and loaded into nets.Discriminator gives the official logits
    D3 = nets.Discriminator.from_meta(bandai["m64"], lv).double()
    D3.load_export_tensors(bandai["t64"])
    x = _x(m, 8, seed=5)
    with torch.no_grad():
        err = rel(D3(x), bandai["d64"](x))
    print(f"official -> nets.Discriminator: {err:.1e}")
    assert err <= 1e-9


def test_export_round_trip_float32(tmp_path):
    """export_tensors (float32) -> file -> load_export_tensors: the parameters come back to float32 rounding
    (<= 1e-6 relative) and the file's forward equals D's (float32, <= 1e-5 relative)."""
    lv = H.build_hierarchy(H.BANDAI_PARENTS, H.BANDAI_FEET)
    torch.manual_seed(1)
    D = _perturb(nets.Discriminator(lv, [8, 4, 4, 4, 2], FRAMES), 2)
    _, t_gen, m_gen = MG.build_case(MG.BANDAI_TINY)
    t, m = mf.with_discriminator(t_gen, m_gen, {k: v.numpy() for k, v in D.export_tensors().items()},
                                 D.meta_section())
    p = str(tmp_path / "d.safetensors")
    mf.write_model(p, t, m)
    t2, m2 = mf.read_model(p)
    assert m2 == m and m2["version"] == 3 and mf.check_model(t2, m2) == []
    D2 = nets.Discriminator.from_meta(m2, lv)
    D2.load_export_tensors(t2)
    worst = max(rel(q, p_) for p_, q in zip(D.parameters(), D2.parameters()))
    x = _x(m, 4, dtype=torch.float32)
    with torch.no_grad():
        err = rel(mf.discriminate_gathered(t2, m2, x), D(x))
    print(f"\nround trip: parameters {worst:.1e}, forward {err:.1e}")
    assert worst <= 1e-6 and err <= 1e-5


# ---------------------------------------------------------------------------------------------------------------
# the model file's discriminator section
# ---------------------------------------------------------------------------------------------------------------

def test_check_model_discriminator_section(bandai, tmp_path):
    t, m = bandai["tensors"], bandai["meta"]
    assert m["version"] == 3 and mf.check_model(t, m) == [] and "encoder" not in m
    p = str(tmp_path / "m.safetensors")
    mf.write_model(p, t, m)
    t2, m2 = mf.read_model(p)
    assert m2 == m and mf.check_model(t2, m2) == []

    def probs(tensors=None, meta=None):
        return mf.check_model(dict(t) if tensors is None else tensors, json.loads(json.dumps(meta or m)))

    for v in (1, 2):
        mv = json.loads(json.dumps(m))
        mv["version"] = v
        assert f"metadata.discriminator: a version-{v} file cannot have a discriminator section (write version 3)" \
            in probs(meta=mv)
    m4 = json.loads(json.dumps(m))
    m4["version"] = 4  # readers accept version 4 (the time_padding version) without the key
    assert probs(meta=m4) == []
    m5 = json.loads(json.dumps(m))
    m5["version"] = 5
    assert "metadata.version: expected one of [1, 2, 3, 4], found 5" in probs(meta=m5)
    bad = dict(t)
    del bad["discriminator.down.3.keep.1.bias"]
    bad["discriminator.down.0.conv.weight"] = np.zeros((1, 3, 8, 4), np.float32)  # no block below level 1
    bad["discriminator.final_linear.1.weight"] = np.zeros((1, 9), np.float32)
    inf = np.array(t["discriminator.final_conv.weight"])
    inf[0, 1, 2, 3] = np.inf
    bad["discriminator.final_conv.weight"] = inf
    nan = np.array(t["discriminator.from_motion.bias"])
    nan[0] = np.nan
    bad["discriminator.from_motion.bias"] = nan
    ps = probs(bad)
    for want in ("tensor 'discriminator.down.3.keep.1.bias': missing (expected shape (4,))",
                 "tensor 'discriminator.down.0.conv.weight': unexpected name",
                 "tensor 'discriminator.final_linear.1.weight': expected shape (1, 8), found (1, 9)",
                 "tensor 'discriminator.final_conv.weight': contains NaN or infinity",
                 "tensor 'discriminator.from_motion.bias': contains NaN or infinity"):
        assert want in ps, (want, ps)
    assert len(ps) == 5, ps
    for key, val, want in (
            ("stddev_group", 0, "metadata.discriminator.stddev_group: expected an integer >= 1, found 0"),
            ("stddev_group", 2.5, "metadata.discriminator.stddev_group: expected an integer >= 1, found 2.5"),
            ("keep_convs", -1, "metadata.discriminator.keep_convs: expected an integer >= 0, found -1"),
            ("keep_convs", True, "metadata.discriminator.keep_convs: expected an integer >= 0, found True"),
            ("channels", [8, 4, 4, 4], "metadata.discriminator.channels: expected 5 integers >= 1"),
            ("channels", [8, 4, 0, 4, 2], "metadata.discriminator.channels: expected 5 integers >= 1"),
            ("training", "long", "metadata.discriminator.training: expected an object, found str")):
        md = json.loads(json.dumps(m))
        md["discriminator"][key] = val
        ps = probs(meta=md)
        assert any(want in s for s in ps), (want, ps)
    md = json.loads(json.dumps(m))
    del md["discriminator"]["stddev_group"]
    assert probs(meta=md) == ["metadata.discriminator: missing key 'stddev_group'"]
    md = json.loads(json.dumps(m))
    md["discriminator"] = [1, 2]
    assert probs(meta=md) == ["metadata.discriminator: expected an object or null, found list"]
    # a generator-only file with discriminator tensors is refused; another keep_convs changes the expected names
    assert "tensor 'discriminator.final_conv.weight': unexpected name" in mf.check_model(t, bandai["m_gen"])
    md = json.loads(json.dumps(m))
    md["discriminator"]["keep_convs"] = 1
    assert "tensor 'discriminator.down.4.keep.1.weight': unexpected name" in probs(meta=md)
    # shapes of §7 for the golden configuration (channels [8, 4, 4, 4, 2], J [4, 5, 10, 12, 22])
    sh = mf.discriminator_tensor_shapes(m)
    assert sh["discriminator.from_motion.weight"] == (22, 1, 2, 4)
    assert sh["discriminator.down.1.conv.weight"] == (5, 3, 8, 4)  # level 1 -> 0: 5 fine entities, each once
    assert sh["discriminator.down.1.skip.weight"] == (4, 1, 8, 4)
    n0 = sum(len(nb) for nb in m["levels"][0]["neighbours"])
    assert sh["discriminator.final_conv.weight"] == (n0, 3, 8, 9)
    assert sh["discriminator.final_linear.0.weight"] == (8, 8 * 4 * 4)
    assert sh["discriminator.final_linear.1.weight"] == (1, 8) and sh["discriminator.final_linear.1.bias"] == (1,)
    assert len(sh) == 2 + 4 * (2 * 2 + 3) + 6


def test_versions_of_combined_files(bandai):
    """The lowest version that holds the content: 1 generator, 2 + encoder, 3 + discriminator (either order)."""
    t_gen, m_gen = bandai["t_gen"], bandai["m_gen"]
    _, t_enc_model, m_enc_model = MG.build_encoder_case(MG.ENC_BANDAI_TINY)
    enc_t = {k: v for k, v in t_enc_model.items() if k.startswith("encoder.")}
    enc_m = m_enc_model["encoder"]
    d_t = {k: v for k, v in bandai["tensors"].items() if k.startswith("discriminator.")}
    d_m = bandai["meta"]["discriminator"]
    assert m_gen["version"] == 1 and mf.content_version(m_gen) == 1
    t_e, m_e = mf.with_encoder(t_gen, m_gen, enc_t, enc_m)
    assert m_e["version"] == 2
    t_ed, m_ed = mf.with_discriminator(t_e, m_e, d_t, d_m)
    t_de, m_de = mf.with_encoder(*mf.with_discriminator(t_gen, m_gen, d_t, d_m), enc_t, enc_m)
    assert m_ed["version"] == m_de["version"] == 3 and m_ed == m_de
    assert set(t_ed) == set(t_de) == set(t_gen) | set(enc_t) | set(d_t)
    assert mf.check_model(t_ed, m_ed) == []
    # replacing a section keeps the other and removes the old tensors
    lv = H.build_hierarchy(H.BANDAI_PARENTS, H.BANDAI_FEET)
    D1 = nets.Discriminator(lv, [8, 4, 4, 4, 2], FRAMES, n_inplace=1)
    t_r, m_r = mf.with_discriminator(t_ed, m_ed, {k: v.numpy() for k, v in D1.export_tensors().items()},
                                     D1.meta_section())
    assert m_r["discriminator"]["keep_convs"] == 1 and "discriminator.down.4.keep.1.weight" not in t_r
    assert m_r["encoder"] == m_ed["encoder"] and all(k in t_r for k in enc_t) and m_r["version"] == 3
    t_r2, m_r2 = mf.with_encoder(t_r, m_r, enc_t, enc_m)
    assert m_r2["version"] == 3 and m_r2 == m_r
    # the generator's tensors are never touched, and a broken section is refused with every problem named
    assert all(t_ed[k] is t_gen[k] for k in t_gen)
    bad = dict(d_t)
    bad.pop("discriminator.final_conv.bias")
    with pytest.raises(mf.ModelFormatError, match="model with discriminator: tensor 'discriminator.final_conv.bias'"):
        mf.with_discriminator(t_gen, m_gen, bad, d_m)


# ---------------------------------------------------------------------------------------------------------------
# export_model --discriminator --encoder-from
# ---------------------------------------------------------------------------------------------------------------

def test_export_model_with_discriminator_and_encoder(tmp_path, capsys):
    """A tiny trainer checkpoint (random G / D with perturbed D biases) exported with --discriminator and the
    encoder of another file: valid version-3 file, the generator equals the plain export, the encoder section is
    copied exactly, and the file's discriminator equals the checkpoint's D forward (float32, <= 1e-5 relative)."""
    from test_train import synthetic_data, tiny_config
    from modi_py import export_model as EM
    from modi_py.train import Trainer, checkpoint_discriminator, export_generator, load_checkpoint
    tr = Trainer(tiny_config(), synthetic_data())
    _perturb(tr.D, 3)
    ck_path = tmp_path / "ck.pt"
    torch.save(tr.state_dict(), ck_path)
    ck = load_checkpoint(ck_path)
    # an encoder file for this generator (random encoder, perturbed biases)
    g_t, g_m = export_generator(ck, "tiny")
    g_t = {k: v.numpy() for k, v in g_t.items()}
    E = _perturb(nets.Encoder(tr.levels, [16, 8, 8, 8, 8], FRAMES, latent=512, hidden=8), 4)
    e_model = str(tmp_path / "e.safetensors")
    mf.write_model(e_model, *mf.with_encoder(g_t, g_m, {k: v.numpy() for k, v in E.export_tensors().items()},
                                             E.meta_section({"iterations": 17, "mask": "prefix:16"})))
    out, plain = str(tmp_path / "ged.safetensors"), str(tmp_path / "g.safetensors")
    EM.main(["--ckpt", str(ck_path), "--out", out, "--discriminator", "--encoder-from", e_model, "--name", "tiny"])
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["version"] == 3 and info["encoder"] and info["discriminator"]
    EM.main(["--ckpt", str(ck_path), "--out", plain, "--name", "tiny"])
    t, m = mf.read_model(out)
    tg, mg = mf.read_model(plain)
    assert mf.check_model(t, m) == [] and m["version"] == 3 and mg["version"] == 1
    assert "discriminator" not in mg and "encoder" not in mg
    assert {k: v for k, v in m.items() if k not in ("version", "encoder", "discriminator")} == \
        {k: v for k, v in mg.items() if k != "version"}
    assert all(np.array_equal(t[k], tg[k]) for k in tg)
    te, me = mf.read_model(e_model)
    assert m["encoder"] == me["encoder"]
    assert all(np.array_equal(t[k], te[k]) for k in te if k.startswith("encoder."))
    dm = m["discriminator"]
    assert (dm["channels"], dm["keep_convs"], dm["stddev_group"]) == ([16, 8, 8, 8, 8], 2, 4)
    assert dm["training"]["iterations"] == 0 and "iteration 0" in dm["training"]["notes"]
    assert set(t) == set(tg) | {k for k in te if k.startswith("encoder.")} | set(mf.discriminator_tensor_shapes(m))
    D = checkpoint_discriminator(ck)
    assert all(torch.equal(p, q) for p, q in zip(D.state_dict().values(), tr.D.state_dict().values()))
    x = _x(m, 8, dtype=torch.float32)
    with torch.no_grad():
        err = rel(mf.discriminate_gathered(t, m, x), D(x))
        spread = float(D(x).std())
    print(f"\nexported D (float32 file) vs the checkpoint's D: {err:.1e} (logit spread {spread:.2f})")
    assert err <= 1e-5 and spread > 1e-3
    # only the discriminator: version 3 without an encoder; a file without an encoder is refused for --encoder-from
    EM.main(["--ckpt", str(ck_path), "--out", out, "--discriminator"])
    t, m = mf.read_model(out)
    assert m["version"] == 3 and "encoder" not in m and mf.check_model(t, m) == []
    with pytest.raises(SystemExit, match="has no encoder section"):
        EM.main(["--ckpt", str(ck_path), "--out", str(tmp_path / "x.safetensors"), "--encoder-from", plain])
    assert not os.path.exists(tmp_path / "x.safetensors")


# ---------------------------------------------------------------------------------------------------------------
# committed discriminator goldens
# ---------------------------------------------------------------------------------------------------------------

GOLDEN_NAMES = {"input", "from_motion.output", "stddev.output", "final_conv.output", "flat",
                "final_linear.0.output", "logits", "logits_first4", "logits_first3", "logits_first1"} | \
    {f"down.{l}.{k}.output" for l in (4, 3, 2, 1) for k in ("keep.0", "keep.1", "conv", "skip")} | \
    {f"down.{l}.output" for l in (4, 3, 2, 1)}


def _load_golden(golden_dir, tag):
    from safetensors import safe_open
    from safetensors.numpy import load_file
    gp = os.path.join(golden_dir, f"discriminate_{tag}.safetensors")
    with safe_open(gp, framework="numpy") as f:
        md = json.loads(f.metadata()["golden"])
    g = load_file(gp)
    if md["layers_file"]:
        g.update(load_file(os.path.join(golden_dir, md["layers_file"])))
    return g, md


@pytest.mark.parametrize("dcfg", [MG.DISC_BANDAI_TINY, MG.DISC_SMALL], ids=["bandai_tiny", "small"])
def test_discriminator_goldens(golden_dir, tmp_path, dcfg):
    tag = dcfg["tag"]
    mp = os.path.join(golden_dir, f"model_{tag}_discriminator.safetensors")
    if not os.path.exists(mp):
        pytest.skip(f"{mp} not generated")
    t, m = mf.read_model(mp)
    g, md = _load_golden(golden_dir, tag)
    files = [mp, os.path.join(golden_dir, f"discriminate_{tag}.safetensors")] + \
        ([os.path.join(golden_dir, md["layers_file"])] if md["layers_file"] else [])
    assert all(os.path.getsize(p) < 1 << 20 for p in files)
    assert mf.check_model(t, m) == [] and m["version"] == 3 and set(g) == GOLDEN_NAMES
    assert md["batch"] == 8 and md["stddev_group"] == 4 and md["model"] == os.path.basename(mp)
    # the generator is the one of the existing goldens (bandai_tiny: model_bandai_tiny; small: the encoder case's)
    gen_file = "model_bandai_tiny.safetensors" if tag == "bandai_tiny" else "model_small_encoder.safetensors"
    tg, mg = mf.read_model(os.path.join(golden_dir, gen_file))
    assert all(np.array_equal(t[k], tg[k]) for k in tg if not k.startswith("encoder."))
    assert {k: v for k, v in m.items() if k not in ("version", "discriminator")} == \
        {k: v for k, v in mg.items() if k not in ("version", "encoder")}
    # our float32 forward on the float32 file reproduces the float64 official-layout goldens
    x = torch.from_numpy(g["input"])
    tr = {}
    errs = {}
    with torch.no_grad():
        errs["logits"] = rel(mf.discriminate_gathered(t, m, x, trace=tr), g["logits"])
        for n in (4, 3, 1):
            errs[f"logits_first{n}"] = rel(mf.discriminate_gathered(t, m, x[:n]), g[f"logits_first{n}"])
    assert set(tr) == GOLDEN_NAMES - {"logits_first4", "logits_first3", "logits_first1"}
    errs["trace"] = max(rel(tr[k], g[k]) for k in tr)
    print(f"\n{tag}: discriminate_gathered float32 vs golden, relative: {errs}")
    assert max(errs.values()) <= 1e-5
    # the goldens see the stddev channel well above the tolerance: the first 4 scored alone differ from the same 4
    # in the B = 8 call, and grouping the samples contiguously ({0..3}, {4..7}) instead of by b mod (B/G) fails
    assert float(np.abs(g["logits_first4"] - g["logits"][:4]).max()) > 20 * 1e-5

    def contiguous(h, group):
        G = min(h.shape[0], group)
        s = torch.sqrt(h.reshape(-1, G, h[0].numel()).var(1, unbiased=False) + 1e-8).mean(1)
        s = s.repeat_interleave(G)[:, None, None, None].expand(-1, 1, *h.shape[2:])
        return torch.cat([h, s], 1)
    import unittest.mock
    with torch.no_grad(), unittest.mock.patch.object(mf, "minibatch_stddev", contiguous):
        wrong = rel(mf.discriminate_gathered(t, m, x), g["logits"])
    print(f"contiguous stddev groups: {wrong:.1e}")
    assert wrong > 20 * 1e-5
    # the script reproduces the committed files
    MG.write_discriminator_case(dcfg, str(tmp_path))
    t_new, m_new = mf.read_model(str(tmp_path / os.path.basename(mp)))
    g_new, md_new = _load_golden(str(tmp_path), tag)
    assert m_new == m and md_new == md and set(t_new) == set(t) and set(g_new) == set(g)
    for a, b in ((t_new, t), (g_new, g)):
        for k in a:
            assert np.abs(a[k] - b[k]).max() <= 1e-6 * max(1.0, np.abs(b[k]).max()), k
