"""Tests of the MoDi encoder (issue 12): official-layout reference, our format's encoder section, the importer's
--encoder, the trainable encoder and its trainer, and the encoder goldens.

Oracles (each pair written independently):
- `reference.OfficialEncoder` (dense masked 5-D weights with the official keys, conv2d over the whole entity plane,
  upfirdn blur) vs `model_format.encode_gathered` (edge by edge on the gathered tensors of MODEL_FORMAT.md §6) on
  the converted state dict: float64, <= 1e-10 relative, with and without masks, stage by stage;
- `nets.Encoder` (grouped conv1d on the edges, the trainer's network) vs `encode_gathered` on its export;
- the importer (`import_official.py --encoder`, run standalone like the Rust CLI) on official-format zip and legacy
  checkpoints vs the W+ the official-layout encoder computes in float64: float32 forward <= 1e-5 relative;
- `train_encoder.evaluate_encoder` position errors vs NumPy edge-FK (`evaluate.decode`).
The measured errors are printed (pytest -s).
"""

import copy
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import run_importer_standalone

torch = pytest.importorskip("torch")

from modi_py import hierarchy as H  # noqa: E402
from modi_py import import_official as IO  # noqa: E402
from modi_py import make_goldens as MG  # noqa: E402
from modi_py import model_format as mf  # noqa: E402
from modi_py import nets  # noqa: E402
from modi_py import official_ckpt as oc  # noqa: E402
from modi_py import reference as R  # noqa: E402
from modi_py import train_encoder as TE  # noqa: E402

SCRIPT = IO.__file__
FRAMES = MG.FRAMES


def rel(a, b) -> float:
    """max |a - b| / max(max |b|, 1)."""
    a, b = torch.as_tensor(a).double(), torch.as_tensor(b).double()
    return float((a - b).abs().max() / max(float(b.abs().max()), 1.0))


@pytest.fixture(scope="module")
def bandai():
    """The Bandai tiny generator (our format) + a random official encoder (float64) and its conversion."""
    e64, tensors, meta = MG.build_encoder_case(MG.ENC_BANDAI_TINY)
    _, t_gen, m_gen = MG.build_case(MG.BANDAI_TINY)
    t64, m64 = R.official_encoder_to_modi(e64.state_dict(), m_gen, dtype=np.float64)
    t64, m64 = mf.with_encoder(t_gen, m_gen, t64, m64)
    return {"e64": e64, "tensors": tensors, "meta": meta, "t64": t64, "m64": m64, "t_gen": t_gen, "m_gen": m_gen}


def _x(meta, B=3, seed=0):
    lv = meta["levels"][-1]
    return torch.randn(B, 4, lv["entities"], lv["frames"], dtype=torch.float64,
                       generator=torch.Generator().manual_seed(seed))


# ---------------------------------------------------------------------------------------------------------------
# masks
# ---------------------------------------------------------------------------------------------------------------

def test_frame_mask_semantics():
    x = torch.randn(2, 4, 22, 64, dtype=torch.float64) + 3.0  # no zeros by chance
    p = R.apply_frame_mask(x, prefix=16)
    assert torch.equal(p[..., :16], x[..., :16]) and (p[..., 16:] == 0).all()
    b = R.apply_frame_mask(x, inbetween=16)
    assert torch.equal(b[..., :16], x[..., :16]) and torch.equal(b[..., 48:], x[..., 48:])
    assert (b[..., 16:48] == 0).all()
    assert R.apply_frame_mask(x) is x
    assert torch.equal(R.apply_frame_mask(x, prefix=64), x) and torch.equal(R.apply_frame_mask(x, inbetween=40), x)
    for spec, ref in (("prefix:16", p), ("inbetween:16", b), ("none", x)):  # the format's mask == the reference's
        assert torch.equal(x * torch.as_tensor(mf.frame_keep(spec, 64)), ref), spec
    assert mf.frame_keep("prefix:5", 8).tolist() == [1, 1, 1, 1, 1, 0, 0, 0]
    assert mf.frame_keep("inbetween:2", 8).tolist() == [1, 1, 0, 0, 0, 0, 1, 1]
    # The Rust engine's rule: a mask that masks nothing or more than the motion is refused (FrameMask, latent.rs).
    assert mf.frame_keep("inbetween:4", 8).tolist() == [1] * 8 and mf.frame_keep("prefix:8", 8).tolist() == [1] * 8
    for bad in ("inbetween:5", "prefix:9"):
        with pytest.raises(ValueError, match="does not fit a 8-frame motion"):
            mf.frame_keep(bad, 8)
    for bad in ("prefix", "prefix:0", "inbetween:-3", "suffix:4", "prefix:1.5"):
        with pytest.raises(ValueError, match="frame mask"):
            mf.parse_mask(bad)
    with pytest.raises(ValueError):
        R.apply_frame_mask(x, prefix=0)
    # mixed: per sample one of none / prefix / in-between, each a valid mask
    keep = TE.mask_keep("mixed", 300, 64, torch.Generator().manual_seed(0))
    kinds = set()
    for row in keep:
        r = row.numpy()
        if r.all():
            kinds.add("none")
        elif r[0] == 1 and r[-1] == 0:
            k = int(r.sum())
            assert 8 <= k <= 48 and np.array_equal(r, mf.frame_keep(f"prefix:{k}", 64))
            kinds.add("prefix")
        else:
            k = int(r[:32].sum())
            assert 8 <= k <= 24 and np.array_equal(r, mf.frame_keep(f"inbetween:{k}", 64))
            kinds.add("inbetween")
    assert kinds == {"none", "prefix", "inbetween"}


# ---------------------------------------------------------------------------------------------------------------
# official layout vs our format
# ---------------------------------------------------------------------------------------------------------------

def test_official_encoder_keys_and_shapes():
    """The published configuration's key layout (spec §4.1-4.2, §5.3) with n_inplace_conv = 1; hidden is
    kept small here (the official 7168 only changes the two predictor shapes)."""
    e = R.OfficialEncoder(H.JASPER_PARENTS, H.JASPER_FEET, hidden=16)
    sd = e.state_dict()
    assert sd["convs.0.0.weight"].shape == (32, 4, 23, 23, 1) and sd["convs.0.0.scale"].shape == (1, 1, 23, 1, 1)
    assert sd["convs.1.convs.0.0.weight"].shape == (32, 32, 23, 23, 3)  # keep conv of the 4 -> 3 block
    assert sd["convs.1.convs.1.0.kernel"].shape == (1, 4)
    assert sd["convs.1.convs.1.1.weight"].shape == (64, 32, 12, 23, 3)  # down conv
    assert sd["convs.1.convs.1.2.bias"].shape == (64,)
    assert sd["convs.1.skip.1.weight"].shape == (64, 32, 12, 23, 1)
    assert "convs.1.convs.2.0.kernel" not in sd  # one keep conv per block (the discriminator has two)
    assert sd["convs.4.convs.1.1.weight"].shape == (256, 128, 4, 5, 3)  # the unused tail block 1 -> 0
    assert sd["final_conv.0.weight"].shape == (256, 257, 4, 4, 3)
    assert sd["final_linear.0.weight"].shape == (256, 4096)
    assert sd["latent_predictor.linear1.weight"].shape == (16, 5120)  # (B, 128, 5, 8) flattened
    assert sd["latent_predictor.linear2.weight"].shape == (7168, 16)
    exp = R.encoder_official_keys(e.levels, e.channels, e.frames, 1, 16, 14, 512, 1)
    assert set(sd) == set(exp)
    assert all(tuple(sd[k].shape) == shp for k, (shp, _) in exp.items())
    assert R.OfficialEncoder(H.JASPER_PARENTS, H.JASPER_FEET, [8, 4, 4, 4, 2], latent=8).hidden == 14 * 8
    # skip mask = pool_dist_0 (the last fine entity of each group); scale = 1/sqrt(C * |row| * U)
    lv3 = e.levels[3]
    m = sd["convs.2.skip.1.mask"][0, 0, :, :, 0]
    assert [int(r.nonzero()[0]) for r in m] == [g[-1] for g in lv3.pool]
    s = sd["convs.2.convs.1.1.scale"].reshape(-1)
    assert torch.allclose(s, torch.tensor([1 / (64 * len(g) * 3) ** 0.5 for g in lv3.pool]))


@pytest.mark.parametrize("case", ["bandai", "jasper"])
def test_official_equals_gathered_float64(bandai, case):
    if case == "bandai":
        e64, t, m = bandai["e64"], bandai["t64"], bandai["m64"]
    else:
        torch.manual_seed(3)
        e64 = R.perturb_encoder_(R.OfficialEncoder(H.JASPER_PARENTS, H.JASPER_FEET, [16, 8, 8, 6, 4], latent=64,
                                                   hidden=24), 4).double()
        _, t_gen, m_gen = MG.build_case(MG.SMALL_FOR_ENCODER)
        t, m = R.official_encoder_to_modi(e64.state_dict(), m_gen, dtype=np.float64)
        t, m = mf.with_encoder(t_gen, m_gen, t, m)
    x = _x(m)
    errs = {}
    with torch.no_grad():
        tr_o, tr_g = {}, {}
        a = e64(x, trace=tr_o)
        b = mf.encode_gathered(t, m, x, trace=tr_g)
        errs["none"] = rel(b, a)
        assert set(tr_o) <= set(tr_g)
        for k in tr_o:
            assert rel(tr_g[k], tr_o[k]) <= 1e-10, k
        for kind in ("prefix", "inbetween"):
            for K in (16, 5):
                a = e64.encode(x, **{kind: K})
                b = mf.encode_gathered(t, m, x, mask=f"{kind}:{K}")
                errs[f"{kind}:{K}"] = rel(b, a)
        keep = torch.ones(3, 64, dtype=torch.float64)  # per-sample keep factors
        keep[1, 20:] = 0
        b = mf.encode_gathered(t, m, x, mask=keep)
        errs["per-sample"] = rel(b[1], e64.encode(x[1:2], prefix=20)[0]) + rel(b[0], e64(x[:1])[0])
    print(f"\n{case}: official-layout vs encode_gathered (float64) relative errors {errs}; "
          f"|W+| max {float(a.abs().max()):.2f}")
    assert max(errs.values()) <= 1e-10


def test_converter_checks_structure(bandai):
    sd = bandai["e64"].state_dict()
    meta = bandai["m_gen"]
    for mutate, msg in [
        (lambda d: d.pop("convs.2.convs.0.1.bias"), "'convs.2.convs.0.1.bias' missing"),
        (lambda d: d.__setitem__("final_linear.1.bias", torch.zeros(2)), "'final_linear.1.bias' expected shape (1,)"),
        (lambda d: d.__setitem__("extra.weight", torch.zeros(1)), "'extra.weight' unexpected"),
        (lambda d: d["convs.3.convs.1.1.mask"].__setitem__((Ellipsis, 0, 4, slice(None)), 1.0),
         "convs.3.convs.1.1.mask does not match"),
        (lambda d: d["convs.1.skip.1.scale"].mul_(2), "convs.1.skip.1.scale: expected 1/sqrt"),
        (lambda d: d["convs.2.skip.0.kernel"].mul_(2), "convs.2.skip.0.kernel: expected"),
    ]:
        d = {k: v.clone() for k, v in sd.items()}
        mutate(d)
        with pytest.raises(ValueError, match=msg.replace("(", r"\(").replace(")", r"\)")):
            R.official_encoder_to_modi(d, meta)
    d_sd = oc.discriminator_state(H.BANDAI_PARENTS, H.BANDAI_FEET, [8, 4, 4, 4, 2], FRAMES)
    with pytest.raises(ValueError, match="looks like a discriminator"):
        R.official_encoder_to_modi(d_sd, meta)
    with pytest.raises(ValueError, match="latent_rec_idx 3 stops at level 2"):
        R.official_encoder_to_modi(sd, meta, latent_rec_idx=3)
    # another stop level and 2 keep convs per block are read from the weights
    torch.manual_seed(5)
    e2 = R.perturb_encoder_(R.OfficialEncoder(H.BANDAI_PARENTS, H.BANDAI_FEET, [8, 4, 4, 4, 2], latent=64,
                                              hidden=8, latent_rec_idx=3, n_inplace_conv=2), 6).double()
    t2, m2 = R.official_encoder_to_modi(e2.state_dict(), meta, dtype=np.float64)
    assert (m2["stop_level"], m2["keep_convs"], m2["hidden"]) == (2, 2, 8)
    t2, m2 = mf.with_encoder(bandai["t_gen"], meta, t2, m2)
    x = _x(m2)
    with torch.no_grad():
        err = rel(mf.encode_gathered(t2, m2, x, mask="prefix:16"), e2.encode(x, prefix=16))
    print(f"\nstop level 2, 2 keep convs: relative error {err:.1e}")
    assert err <= 1e-10


# ---------------------------------------------------------------------------------------------------------------
# the model file's encoder section
# ---------------------------------------------------------------------------------------------------------------

def test_check_model_encoder_section(bandai, tmp_path):
    t, m = bandai["tensors"], bandai["meta"]
    assert m["version"] == 2 and mf.check_model(t, m) == []
    assert bandai["m_gen"]["version"] == 1 and "encoder" not in bandai["m_gen"]  # generator-only files stay v1
    p = str(tmp_path / "m.safetensors")
    mf.write_model(p, t, m)
    t2, m2 = mf.read_model(p)
    assert m2 == m and mf.check_model(t2, m2) == []

    def probs(tensors=None, meta=None):
        return mf.check_model(dict(t) if tensors is None else tensors, json.loads(json.dumps(meta or m)))

    m1 = json.loads(json.dumps(m))
    m1["version"] = 1
    assert any("version-1 file cannot have an encoder" in s for s in probs(meta=m1))
    m3 = json.loads(json.dumps(m))
    m3["version"] = 3  # readers accept a version-3 file without a discriminator (writers emit 2 for it)
    assert probs(meta=m3) == []
    m4 = json.loads(json.dumps(m))
    m4["version"] = 4  # readers accept version 4 (the time_padding version) without the key
    assert probs(meta=m4) == []
    m5 = json.loads(json.dumps(m))
    m5["version"] = 5
    assert any("metadata.version: expected one of [1, 2, 3, 4], found 5" in s for s in probs(meta=m5))
    bad = dict(t)
    del bad["encoder.down.3.skip.weight"]
    bad["encoder.down.1.conv.weight"] = np.zeros((1, 3, 8, 4), np.float32)  # no block at the stop level
    bad["encoder.predictor.0.bias"] = np.zeros(5, np.float32)
    nan = np.array(t["encoder.down.2.keep.0.weight"])
    nan[0, 0, 0, 0] = np.nan
    bad["encoder.down.2.keep.0.weight"] = nan
    ps = probs(bad)
    for want in ("tensor 'encoder.down.3.skip.weight': missing (expected shape (10, 1, 4, 4))",
                 "tensor 'encoder.down.1.conv.weight': unexpected name",
                 "tensor 'encoder.predictor.0.bias': expected shape (32,), found (5,)",
                 "tensor 'encoder.down.2.keep.0.weight': contains NaN or infinity"):
        assert want in ps, (want, ps)
    me = json.loads(json.dumps(m))
    me["encoder"]["n_latent"] = 13
    assert any("encoder.n_latent: expected 14" in s for s in probs(meta=me))
    me = json.loads(json.dumps(m))
    me["encoder"]["channels"] = [8, 4]
    me["encoder"]["training"]["mask"] = "sideways"
    ps = probs(meta=me)
    assert any("encoder.channels: expected 5 integers" in s for s in ps) and any("training.mask" in s for s in ps)
    # a generator-only file with encoder tensors is refused too
    gen_only = {k: v for k, v in t.items()}
    assert any("'encoder.from_motion.weight': unexpected name" in s for s in mf.check_model(gen_only, bandai["m_gen"]))
    # shapes of §6 for the golden configuration
    sh = mf.encoder_tensor_shapes(m)
    assert sh["encoder.from_motion.weight"] == (22, 1, 2, 4)  # C[L-1] = 2 at the finest level
    assert sh["encoder.down.4.conv.weight"] == (22, 3, 4, 2)  # every fine entity once (Bandai pools cover all)
    assert sh["encoder.predictor.0.weight"] == (32, 4 * 5 * 8) and sh["encoder.predictor.1.weight"] == (14 * 64, 32)


# ---------------------------------------------------------------------------------------------------------------
# nets.Encoder
# ---------------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("keep_convs,stop", [(1, 1), (2, 0)])
def test_nets_encoder_equals_gathered_and_official(bandai, keep_convs, stop):
    lv = H.build_hierarchy(H.BANDAI_PARENTS, H.BANDAI_FEET)
    torch.manual_seed(9)
    E = nets.Encoder(lv, [8, 4, 4, 6, 2], FRAMES, latent=64, stop_level=stop, keep_convs=keep_convs,
                     hidden=16).double()
    with torch.no_grad():
        for n, p in E.named_parameters():
            if n.endswith("bias"):
                p.normal_(0, 0.3)
    t = {k: v.numpy() for k, v in E.export_tensors(torch.float64).items()}
    t, m = mf.with_encoder(bandai["t_gen"], bandai["m_gen"], t, E.meta_section({"mask": "prefix:16"}))
    x = _x(m)
    errs = {}
    with torch.no_grad():
        for mask in (None, "prefix:16", "inbetween:16"):
            errs[str(mask)] = rel(E(x, mask=mask), mf.encode_gathered(t, m, x, mask=mask))
        E2 = nets.Encoder.from_meta(m, lv).double()
        E2.load_export_tensors(t)
        errs["reloaded"] = rel(E2(x), E(x))
    print(f"\nnets.Encoder (keep {keep_convs}, stop {stop}) vs encode_gathered float64: {errs}")
    assert max(errs.values()) <= 1e-10
    # the official encoder converted and loaded into nets.Encoder gives the official W+
    e64 = bandai["e64"]
    E3 = nets.Encoder.from_meta(bandai["m64"], lv).double()
    E3.load_export_tensors(bandai["t64"])
    with torch.no_grad():
        err = rel(E3(x, mask="inbetween:16"), e64.encode(x, inbetween=16))
    print(f"official -> nets.Encoder: {err:.1e}")
    assert err <= 1e-10


# ---------------------------------------------------------------------------------------------------------------
# import_official.py --encoder
# ---------------------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def case_dirs(tmp_path_factory):
    """The CLI encoder case (`official_ckpt encoder-case`) in zip and legacy serialisation."""
    out = {}
    for legacy in (False, True):
        d = tmp_path_factory.mktemp("legacy" if legacy else "zip")
        info = oc.write_encoder_case(str(d), legacy=legacy)
        assert sorted(os.listdir(d)) == sorted(info["files"])
        out["legacy" if legacy else "zip"] = d
    return out


_run_standalone = run_importer_standalone


@pytest.mark.parametrize("which", ["zip", "legacy"])
def test_import_with_encoder_matches_official(case_dirs, tmp_path, which):
    d = case_dirs[which]
    out, out_g = str(tmp_path / "m.safetensors"), str(tmp_path / "g.safetensors")
    r = _run_standalone(tmp_path, "--ckpt", str(d / "G.pt"), "--data", str(d / "edge_rot_data.npy"), "--out", out,
                        "--encoder", str(d / "E.pt"))
    assert r.returncode == 0, r.stderr
    assert "encoder channels [16, 8, 8, 8, 4], stop level 1, hidden 64" in r.stdout
    tensors, meta = mf.read_model(out)
    assert mf.check_model(tensors, meta) == []
    assert meta["version"] == 2
    enc = meta["encoder"]
    assert (enc["channels"], enc["stop_level"], enc["keep_convs"], enc["hidden"], enc["n_latent"]) == \
        ([16, 8, 8, 8, 4], 1, 1, 64, 14)
    assert enc["training"]["mask"] == "none" and "G.pt" in enc["training"]["notes"]
    # the generator part equals a generator-only import (which stays version 1, as before)
    assert IO.main(["--ckpt", str(d / "G.pt"), "--data", str(d / "edge_rot_data.npy"), "--out", out_g]) == 0
    tg, mg = mf.read_model(out_g)
    assert mg["version"] == 1 and "encoder" not in mg
    assert {k: v for k, v in meta.items() if k not in ("version", "encoder")} == \
        {k: v for k, v in mg.items() if k != "version"}
    assert set(tensors) - set(tg) == set(mf.encoder_tensor_shapes(meta))
    assert all(np.array_equal(tensors[k], tg[k]) for k in tg)
    # W+ of the float32 file (our forward, float32) vs the official-layout encoder in float64
    x = torch.from_numpy(np.load(d / "x.npy"))
    errs = {}
    for tag, mask in (("wplus", None), ("wplus_prefix16", "prefix:16"), ("wplus_inbetween16", "inbetween:16")):
        ref = np.load(d / f"{tag}.npy")
        with torch.no_grad():
            errs[tag] = rel(mf.encode_gathered(tensors, meta, x, mask=mask), ref)
    print(f"\n{which}: imported encoder (float32) vs official-layout float64, relative to |W+|: {errs}")
    assert max(errs.values()) <= 1e-5


def _enc_variant(case_dirs, tmp_path, mutate, name="variant.pt"):
    ck = torch.load(case_dirs["zip"] / "E.pt", map_location="cpu", weights_only=False)
    ck["e"] = {k: v.clone() for k, v in ck["e"].items()}
    mutate(ck)
    p = str(tmp_path / name)
    torch.save(ck, p)
    return p


def _expect_refusal(case_dirs, tmp_path, capsys, enc, *messages):
    d = case_dirs["zip"]
    out = str(tmp_path / "out.safetensors")
    rc = IO.main(["--ckpt", str(d / "G.pt"), "--data", str(d / "edge_rot_data.npy"), "--out", out, "--encoder", enc])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert enc in err, err
    for msg in messages:
        assert msg in err, (msg, err)
    assert not os.path.exists(out)
    assert [f for f in os.listdir(tmp_path) if f.startswith(".tmp-")] == []


def test_import_refuses_bad_encoders(case_dirs, tmp_path, capsys):
    def set_(key, value):
        return lambda ck: ck["e"].__setitem__(key, value)

    cases = [
        (lambda ck: ck["e"].pop("convs.2.convs.0.0.weight"),
         ["'convs.2.convs.0.0.weight' missing (expected shape (8, 8, 12, 12, 3))"]),
        (set_("convs.3.skip.1.weight", torch.zeros(8, 8, 5, 10, 3)),
         ["'convs.3.skip.1.weight' expected shape (8, 8, 5, 10, 1), found (8, 8, 5, 10, 3)"]),
        (lambda ck: ck["e"]["convs.1.convs.1.1.mask"].__setitem__((Ellipsis, 0, 5, slice(None)), 1.0),
         ["convs.1.convs.1.1.mask does not match the pooling hierarchy"]),
        (lambda ck: ck["e"].__setitem__("noise.weight", torch.zeros(3)), ["'noise.weight' unexpected"]),
        (lambda ck: ck["e"]["convs.0.0.weight"].__setitem__((0, 0, 0, 0, 0), float("nan")),
         ["convs.0.0.weight: contains NaN"]),
        (lambda ck: setattr(ck["args"], "latent", 256), ["args.latent: expected 512", "found 256"]),
        (set_("latent_predictor.linear2.weight", torch.zeros(13 * 512, 64)),
         ["'latent_predictor.linear2.weight' expected shape (7168, 64)", "n_latent 14", "found (6656, 64)"]),
        (lambda ck: setattr(ck["args"], "encoder_latent_rec_idx", 3),
         ["'latent_predictor.linear1.weight' expected input size 1280", "found 320"]),
        (lambda ck: ck.pop("e"), ["key 'e' is missing"]),
    ]
    for i, (mutate, msgs) in enumerate(cases):
        _expect_refusal(case_dirs, tmp_path, capsys, _enc_variant(case_dirs, tmp_path, mutate, f"v{i}.pt"), *msgs)
    # a discriminator state dict given as the encoder, and the generator checkpoint given as --encoder
    d_sd = oc.discriminator_state(H.JASPER_PARENTS, H.JASPER_FEET, [16, 8, 8, 8, 4], FRAMES)
    p = _enc_variant(case_dirs, tmp_path, lambda ck: ck.__setitem__("e", d_sd), "d_as_e.pt")
    _expect_refusal(case_dirs, tmp_path, capsys, p, "key 'latent_predictor.linear1.weight' missing",
                    "this is a discriminator state dict")
    _expect_refusal(case_dirs, tmp_path, capsys, str(case_dirs["zip"] / "G.pt"), "key 'e' is missing",
                    "generator/discriminator checkpoint of train.py")
    _expect_refusal(case_dirs, tmp_path, capsys, str(tmp_path / "nope.pt"), "checkpoint file not found")


class _RunsCode:
    """Pickles as a call of `fn(*args)`: what a malicious checkpoint does to run code while it is loaded."""

    def __init__(self, fn, *args):
        self.fn, self.args = fn, args

    def __reduce__(self):
        return self.fn, self.args


def test_encoder_checkpoint_that_runs_code_is_refused(case_dirs, tmp_path):
    marker = tmp_path / "pwned"
    p = _enc_variant(case_dirs, tmp_path, lambda ck: ck.__setitem__("args", _RunsCode(os.system, f"touch {marker}")),
                     "evil.pt")
    d = case_dirs["zip"]
    out = str(tmp_path / "evil.safetensors")
    r = _run_standalone(tmp_path, "--ckpt", str(d / "G.pt"), "--data", str(d / "edge_rot_data.npy"), "--out", out,
                        "--encoder", p)
    assert r.returncode == 2, r.stderr
    assert f"refusing to load global '{os.system.__module__}.system'" in r.stderr and p in r.stderr, r.stderr
    assert not marker.exists() and not os.path.exists(out)


def test_encoder_args_keep_the_published_quirk(case_dirs):
    ck = torch.load(case_dirs["zip"] / "E.pt", map_location="cpu", weights_only=False)
    a = ck["args"]
    assert (a.n_inplace_conv, a.encoder_latent_rec_idx, a.n_latent_predict, a.n_frames) == (2, 4, 14, 0)
    assert set(ck) == {"e", "e_optim", "args"} and ck["e_optim"]["state"]
    assert "convs.1.convs.2.0.kernel" not in ck["e"]  # built with 1 keep conv despite the args
    assert IO._mask_of_n_frames(16) == "prefix:16" and IO._mask_of_n_frames(-8) == "inbetween:8"


# ---------------------------------------------------------------------------------------------------------------
# trainer
# ---------------------------------------------------------------------------------------------------------------

def _synthetic(n=12, seed=0):
    from test_train import synthetic_data
    d = synthetic_data(n, seed)
    d["heldout"] = synthetic_data(6, seed + 1)["train"]
    return d


def _tiny_model(data, latent=32):
    lv = H.build_hierarchy(H.BANDAI_PARENTS, H.BANDAI_FEET)
    torch.manual_seed(0)
    G = nets.Generator(lv, [16, 8, 8, 8, 8], FRAMES, latent=latent)
    meta = mf.make_meta(name="tiny", joint_names=H.BANDAI_NAMES, parents=H.BANDAI_PARENTS, offsets=data["offsets"],
                        offset_unit="cm", fps=30, foot_joints=["Foot_L", "Foot_R"], channels=[16, 8, 8, 8, 8],
                        frames=FRAMES, mean=data["mean"], std=data["std"], provenance={"iterations": 0},
                        latent_dim=latent)
    return {k: v.numpy() for k, v in G.export_tensors().items()}, meta


def test_train_encoder_smoke(tmp_path):
    """Loss decreases on a fixed batch, G stays frozen, the written file is valid and its encoder equals the
    trainer's, resume is exact."""
    data = _synthetic()
    gen_t, meta = _tiny_model(data)
    G = TE.load_generator(gen_t, meta)
    g_before = copy.deepcopy(G.state_dict())
    x = TE.clips_for_model(data, meta, "train")
    cfg = TE.default_config()
    cfg.update(hidden=48, batch=4, mask="mixed")
    tr = TE.EncoderTrainer(G, meta, x, cfg)
    assert tr.E.n_latent == 14 and tr.cfg["stop_level"] == 1 and tr.cfg["channels"] == [16, 8, 8, 8, 8]
    xb = torch.as_tensor(x[:4])
    keep = TE.mask_keep("prefix:32", 4, 64)
    losses = [tr.step(xb, keep)["loss"] for _ in range(25)]
    print(f"\nfixed-batch loss: first {losses[0]:.1f}, last {losses[-1]:.1f}")
    assert losses[-1] < 0.5 * losses[0]
    assert all(torch.equal(v, G.state_dict()[k]) for k, v in g_before.items())
    assert all(p.grad is None for p in G.parameters())
    # random batches, checkpoint, exact resume
    for _ in range(2):
        tr.step()
    ck = tmp_path / "enc.pt"
    tr.save(ck)
    a = [tr.step() for _ in range(2)]
    tr2 = TE.EncoderTrainer(G, meta, x, cfg)
    tr2.load_state_dict(TE.load_encoder_checkpoint(ck))
    b = [tr2.step() for _ in range(2)]
    assert a == b
    assert all(torch.equal(p, q) for p, q in zip(tr.E.parameters(), tr2.E.parameters()))
    # the written model
    out = str(tmp_path / "m.safetensors")
    TE.write_encoder_model(out, gen_t, meta, tr.E, {"iterations": tr.step_i, "mask": "mixed", "data": "synthetic"})
    t2, m2 = mf.read_model(out)
    assert mf.check_model(t2, m2) == [] and m2["version"] == 2
    assert m2["encoder"]["training"]["iterations"] == 29 and m2["encoder"]["training"]["mask"] == "mixed"
    assert {k: v for k, v in m2.items() if k not in ("version", "encoder")} == \
        {k: v for k, v in meta.items() if k != "version"}
    assert all(np.array_equal(t2[k], gen_t[k]) for k in gen_t)
    with torch.no_grad():
        err = rel(mf.encode_gathered(t2, m2, xb, mask="inbetween:16"), tr.E(xb, mask="inbetween:16"))
    print(f"written encoder vs trainer's (float32): {err:.1e}")
    assert err <= 1e-5


def test_evaluate_encoder_against_numpy_fk():
    from modi_py.evaluate import decode
    data = _synthetic()
    gen_t, meta = _tiny_model(data)
    G = TE.load_generator(gen_t, meta)
    torch.manual_seed(2)
    E = nets.Encoder(TE.model_levels(meta), [16, 8, 8, 8, 8], FRAMES, latent=32, hidden=16).eval()
    x = TE.clips_for_model(data, meta, "heldout")
    res = TE.evaluate_encoder(E, G, meta, x, mask="prefix:16", batch=4)
    with torch.no_grad():
        rec = G.synthesis(E(torch.as_tensor(x), mask="prefix:16")).double().numpy()
    mean, std = TE.model_tables(meta)
    pr = decode(rec, mean, std, np.asarray(meta["skeleton"]["offsets"]), meta["skeleton"]["parents"])  # metres
    px = decode(x, mean, std, np.asarray(meta["skeleton"]["offsets"]), meta["skeleton"]["parents"])
    e = np.linalg.norm(pr - px, axis=-1) * 1000  # (N, T, J) mm
    legs = [i for i, n in enumerate(meta["skeleton"]["joint_names"]) if TE.body_part(n) == "legs"]
    c = np.asarray(meta["levels"][-1]["contact_entities"])
    acc = ((rec[:, 0, c] > 0.5) == (x[:, 0, c] > 0.5)).mean()
    print(f"\nevaluate: {res['pos_global_mm']['mean']:.3f} mm vs numpy {e.mean():.3f} mm")
    assert res["clips"] == 6 and res["mask"] == "prefix:16"
    assert abs(res["rec_mse"] - ((rec - x) ** 2).mean()) <= 1e-5 * res["rec_mse"]
    assert abs(res["pos_global_mm"]["mean"] - e.mean()) <= 1e-3 * e.mean()
    assert abs(res["pos_global_mm"]["p95"] - np.percentile(e, 95)) <= 1e-3 * e.mean()
    assert abs(res["pos_global_mm"]["by_part"]["legs"] - e[:, :, legs].mean()) <= 1e-3 * e.mean()
    assert abs(res["contact_accuracy"] - acc) <= 1e-9
    assert [TE.body_part(n) for n in ("Head", "Neck", "LowerArm_L", "Hand_R", "Foot_L", "UpperLeg_R", "Hips",
                                      "Chest", "LeftForeArm", "RightUpLeg")] == \
        ["head", "head", "arms", "arms", "legs", "legs", "torso", "torso", "arms", "legs"]


def test_train_encoder_cli(tmp_path, capsys):
    """The command line on a tiny model and dataset cache: trains, writes the model / checkpoint / CSV, resumes,
    refuses a changed option, and --eval reports the held-out metrics."""
    data = _synthetic()
    gen_t, meta = _tiny_model(data)
    model = str(tmp_path / "g.safetensors")
    mf.write_model(model, gen_t, meta)
    cache = tmp_path / "data"
    cache.mkdir()
    np.savez(cache / "bandai_clips.npz", train=data["train"], heldout=data["heldout"], mean=data["mean"],
             std=data["std"], offsets=data["offsets"], parents=np.array(data["parents"]),
             names=np.array(data["names"]), fps=np.array(30.0), stats=np.array(json.dumps({})))
    out = str(tmp_path / "m.safetensors")
    ck = str(tmp_path / "enc.pt")
    base = ["--model", model, "--data", str(cache), "--out", out, "--ckpt", ck, "--hidden", "16", "--batch", "4",
            "--threads", "1", "--log-every", "1"]
    TE.main(base + ["--iters", "3", "--mask", "inbetween:16"])
    err = capsys.readouterr().err
    assert "step 3 " in err and "wrote" in err
    t, m = mf.read_model(out)
    assert mf.check_model(t, m) == [] and m["encoder"]["training"]["iterations"] == 3
    assert m["encoder"]["training"]["mask"] == "inbetween:16" and "training split only (12 clips)" in \
        m["encoder"]["training"]["data"]
    TE.main(base + ["--iters", "5"])
    assert "resumed" in capsys.readouterr().err
    rows = open(tmp_path / "encoder_log.csv").read().splitlines()
    assert rows[0] == ",".join(TE.LOG_KEYS) and len(rows) == 6
    with pytest.raises(SystemExit, match="checkpoint has hidden = 16"):
        TE.main(base[:-6] + ["--hidden", "8", "--iters", "6"])
    with pytest.raises(SystemExit, match="is the input --model"):
        TE.main(["--model", model, "--data", str(cache), "--out", model])
    js = str(tmp_path / "eval.json")
    TE.main(["--eval", "--model", out, "--data", str(cache), "--json", js, "--threads", "1"])
    res = json.load(open(js))
    assert res["clips"] == 6 and {"rec_mse", "pos_global_mm", "pos_local_mm", "contact_accuracy"} <= set(res)
    # --clips: the same metrics on windows from a file (here the first 2 held-out windows): equal to the held-out
    # run's numbers on those windows computed with the library function
    from modi_py import dataset as ds
    held = TE.clips_for_model(ds.load(cache), mf.read_model(out)[1], "heldout")[:2]
    clips = str(tmp_path / "clips.npy")
    np.save(clips, held)
    js2 = str(tmp_path / "eval_clips.json")
    TE.main(["--eval", "--model", out, "--clips", clips, "--json", js2, "--threads", "1"])
    r2 = json.load(open(js2))
    tensors, meta = mf.read_model(out)
    E = TE.Encoder.from_meta(meta, TE.model_levels(meta))
    E.load_export_tensors(tensors)
    want = TE.evaluate_encoder(E.eval(), TE.load_generator(tensors, meta), meta, held)
    assert r2["clips"] == 2 and r2["rec_mse"] == pytest.approx(want["rec_mse"], rel=1e-6)
    assert r2["pos_local_mm"]["mean"] == pytest.approx(want["pos_local_mm"]["mean"], rel=1e-6)
    np.save(clips, held[:, :, :5])
    with pytest.raises(SystemExit, match="expected normalised windows"):
        TE.main(["--eval", "--model", out, "--clips", clips])
    with pytest.raises(SystemExit, match="has no encoder section"):
        TE.main(["--eval", "--model", model, "--data", str(cache)])
    # --init-from: a fresh run starts from another file's encoder (0 iterations: exactly its weights).
    out2, ck2 = str(tmp_path / "warm.safetensors"), str(tmp_path / "warm.pt")
    TE.main(["--model", model, "--data", str(cache), "--out", out2, "--ckpt", ck2, "--hidden", "16", "--batch", "4",
             "--threads", "1", "--mask", "inbetween:16", "--iters", "0", "--init-from", out])
    assert "warm start from the encoder of m.safetensors (5 iterations)" in capsys.readouterr().err
    t2, m2 = mf.read_model(out2)
    t, _ = mf.read_model(out)  # the 5-iteration file it started from
    enc_keys = [k for k in t if k.startswith("encoder.")]
    worst = max(float(np.abs(t2[k] - t[k]).max()) for k in enc_keys)
    print(f"\n--init-from round trip of the encoder tensors: max abs {worst:.1e}")
    assert worst <= 1e-6 and "warm start" in m2["encoder"]["training"]["notes"]
    with pytest.raises(SystemExit, match="encoder hidden = 16, this run has 8"):
        TE.main(["--model", model, "--data", str(cache), "--out", str(tmp_path / "x.safetensors"), "--ckpt",
                 str(tmp_path / "x.pt"), "--hidden", "8", "--iters", "0", "--init-from", out])


# ---------------------------------------------------------------------------------------------------------------
# committed encoder goldens
# ---------------------------------------------------------------------------------------------------------------

GOLDEN_NAMES = {"input", "from_motion.output", "flat", "predictor.0.output", "wplus", "wplus_prefix16",
                "wplus_inbetween16"} | {f"down.{l}.{k}" for l in (4, 3, 2)
                                        for k in ("keep.0.output", "conv.output", "skip.output", "output")}


@pytest.mark.parametrize("ecfg", [MG.ENC_BANDAI_TINY, MG.ENC_SMALL], ids=["bandai_tiny", "small"])
def test_encoder_goldens(golden_dir, tmp_path, ecfg):
    from safetensors.numpy import load_file
    tag = ecfg["tag"]
    mp, gp = (os.path.join(golden_dir, f"model_{tag}_encoder.safetensors"),
              os.path.join(golden_dir, f"encode_{tag}.safetensors"))
    assert os.path.getsize(mp) < 1 << 20 and os.path.getsize(gp) < 1 << 20
    t, m = mf.read_model(mp)
    g = load_file(gp)
    assert mf.check_model(t, m) == [] and m["version"] == 2 and set(g) == GOLDEN_NAMES
    if tag == "bandai_tiny":  # the same generator as model_bandai_tiny.safetensors
        tg, mg = mf.read_model(os.path.join(golden_dir, "model_bandai_tiny.safetensors"))
        assert all(np.array_equal(t[k], tg[k]) for k in tg)
        assert {k: v for k, v in m.items() if k not in ("version", "encoder")} == \
            {k: v for k, v in mg.items() if k != "version"}
    # our float32 forward on the float32 file reproduces the float64 official-layout goldens
    x = torch.from_numpy(g["input"])
    errs, tr = {}, {}
    with torch.no_grad():
        for k, mask in (("wplus", None), ("wplus_prefix16", "prefix:16"), ("wplus_inbetween16", "inbetween:16")):
            errs[k] = rel(mf.encode_gathered(t, m, x, mask=mask, trace=tr if mask is None else None), g[k])
    for k in GOLDEN_NAMES - {"input", "wplus_prefix16", "wplus_inbetween16"}:  # the intermediates (no mask)
        assert rel(tr[k], g[k]) <= 1e-5, k
    print(f"\n{tag}: encode_gathered float32 vs golden, relative: {errs}")
    assert max(errs.values()) <= 1e-5
    # the script reproduces the committed files
    MG.write_encoder_case(ecfg, str(tmp_path))
    t_new, m_new = mf.read_model(str(tmp_path / os.path.basename(mp)))
    g_new = load_file(str(tmp_path / os.path.basename(gp)))
    assert m_new == m and set(t_new) == set(t) and set(g_new) == set(g)
    for a, b in ((t_new, t), (g_new, g)):
        for k in a:
            assert np.abs(a[k] - b[k]).max() <= 1e-6 * max(1.0, np.abs(b[k]).max()), k
