"""The generator's time padding (`nets.Generator(time_padding=...)`, the issue-9 ablation, and the model format's
`"time_padding"`, version 4).

With "replicate", a keep conv, an up conv (transposed conv + blur) and the to-motion skip upsampling map a signal
that is constant in time to one that is constant in time, edge frames included (the zero padding of the official
code does not: its edge frames see zeros); the interior frames equal the zero-padded ones.

Model format (MODEL_FORMAT.md "time_padding"): writers omit the key for zeros (version 1, files unchanged) and
write `"time_padding": "replicate"` with version 4; a version < 4 file with the key, or any other value, is refused.
Oracles:
- `model_format.forward_gathered` (written from the format's formulas, gathered (B, C, J, T) layout) vs the
  trainer's `nets.Generator` (entity-major grouped convs, `pad_time`), float64, random G with random biases:
  <= 1e-12 relative, both paddings;
- the committed golden `forward_bandai_tiny_replicate(_layers).safetensors` (nets.Generator in float64, stored as
  float32) vs forward_gathered on `model_bandai_tiny_replicate.safetensors`: float64 <= 1e-6, float32 <= 1e-5
  relative to each tensor's max |value|; the same G with zero padding misses it by far;
- export -> file -> `Generator.from_model` keeps the padding; the trainer's export, compact-checkpoint resume and
  `export_model` write / check it.
"""
import json
import os

import numpy as np
import pytest
import torch
from safetensors import safe_open
from safetensors.numpy import load_file

from modi_py import hierarchy as H
from modi_py import make_goldens as MG
from modi_py import model_format as mf
from modi_py import nets

FRAMES = [4, 8, 16, 32, 64]


def _levels():
    names, parents = H.BANDAI_NAMES, H.BANDAI_PARENTS
    return H.build_hierarchy(parents, [names.index("Foot_L"), names.index("Foot_R")])


def _rel(a, b) -> float:
    """max |a - b| / max(1, max |b|)."""
    a, b = (np.asarray(v.detach().numpy() if hasattr(v, "detach") else v, np.float64) for v in (a, b))
    return float(np.abs(a - b).max() / max(1.0, np.abs(b).max()))


def _random_g(time_padding: str, channels=(8, 4, 4, 4, 4), latent: int = 16, seed: int = 0) -> nets.Generator:
    """A nets.Generator with random weights and random (non-default) biases, modulation biases and constant."""
    torch.manual_seed(seed)
    G = nets.Generator(_levels(), list(channels), FRAMES, latent=latent, n_mlp=2, time_padding=time_padding)
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for name, p in G.named_parameters():
            if name.endswith("bias"):
                p.add_(0.3 * torch.randn(p.shape, generator=g) / (0.01 if name.startswith("mapping") else 1))
    return G


def _meta(G: nets.Generator, **kw) -> dict:
    J = G.levels[-1].entities
    rs = np.random.RandomState(3)
    return G.make_meta(name="test", joint_names=H.BANDAI_NAMES, parents=H.BANDAI_PARENTS,
                       offsets=np.zeros((len(H.BANDAI_NAMES), 3)), offset_unit="cm", fps=30,
                       foot_joints=["Foot_L", "Foot_R"], mean=rs.randn(J, 4), std=rs.rand(J, 4) + 0.1,
                       provenance={}, **kw)


@pytest.mark.parametrize("kind", ["keep", "up"])
def test_replicate_padding_keeps_a_constant_signal_constant(kind):
    torch.manual_seed(0)
    lv = _levels()
    conv = nets._keep_conv(6, 5, 3, lv[2].neighbours) if kind == "keep" else nets._up_conv(6, 5, lv[2])
    j_in = lv[2].entities if kind == "keep" else lv[1].entities
    x = torch.randn(2, j_in, 6, 1).expand(2, j_in, 6, 8).contiguous()  # constant over 8 frames
    zero = conv(x)
    conv.time_padding = "replicate"
    rep = conv(x)
    spread_rep = (rep - rep[..., :1]).abs().max().item()
    spread_zero = (zero - zero[..., :1]).abs().max().item()
    interior = (rep[..., 2:-2] - zero[..., 2:-2]).abs().max().item()
    print(f"{kind}: replicate spread over time {spread_rep:.1e}, zeros {spread_zero:.2f}, interior difference {interior:.1e}")
    assert spread_rep < 1e-5 and spread_zero > 1e-2 and interior < 1e-5


def test_generator_option_reaches_every_conv_and_the_skip():
    lv = _levels()
    G = nets.Generator(lv, [8, 4, 4, 4, 4], FRAMES, latent=16, n_mlp=2, time_padding="replicate")
    convs = [m for m in G.modules() if isinstance(m, nets.EdgeConv)]
    assert convs and all(m.time_padding == "replicate" for m in convs)
    assert all(m.time_padding == "zeros" for m in nets.Discriminator(lv, [8, 4, 4, 4, 4], FRAMES).modules()
               if isinstance(m, nets.EdgeConv))
    layer = G.layers["to_motion_2"]
    skip = torch.randn(1, lv[1].entities, 4, 1).expand(1, lv[1].entities, 4, 8).contiguous()
    x = torch.randn(1, lv[2].entities, 4, 16)
    w = torch.randn(1, 16)
    with_skip = layer(x, w, skip) - layer(x, w, None)  # the upsampled, unpooled skip alone
    assert (with_skip - with_skip[..., :1]).abs().max().item() < 1e-5
    with pytest.raises(ValueError, match="time_padding"):
        nets.Generator(lv, [8, 4, 4, 4, 4], FRAMES, latent=16, n_mlp=2, time_padding="reflect")
    assert np.isfinite(G.synthesis(torch.randn(1, G.n_latent, 16)).detach().numpy()).all()


def test_gathered_padding_helpers_by_hand():
    """`_pad_edges`, `_upsample_time` and `_blur_valid` of model_format against hand-written values."""
    x = torch.tensor([[1.0, 2.0, 4.0]], dtype=torch.float64)
    assert mf._pad_edges(x, 2, "replicate").tolist() == [[1, 1, 1, 2, 4, 4, 4]]
    assert mf._pad_edges(x, 1, "zeros").tolist() == [[0, 1, 2, 4, 0]]
    # u[2t] = .25 s[t-1] + .75 s[t], u[2t+1] = .75 s[t] + .25 s[t+1], s[-1] := s[0], s[T] := s[T-1]
    want = [1, .75 * 1 + .25 * 2, .25 * 1 + .75 * 2, .75 * 2 + .25 * 4, .25 * 2 + .75 * 4, 4]
    assert torch.allclose(mf._upsample_time(x, "replicate")[0], torch.tensor(want, dtype=torch.float64))
    want0 = [.75 * 1, .75 * 1 + .25 * 2, .25 * 1 + .75 * 2, .75 * 2 + .25 * 4, .25 * 2 + .75 * 4, .75 * 4]
    assert torch.allclose(mf._upsample_time(x)[0], torch.tensor(want0, dtype=torch.float64))
    z = torch.arange(7, dtype=torch.float64)
    assert torch.allclose(mf._blur_valid(z), torch.tensor([.25 * n + .75 * (n + 1) + .75 * (n + 2) + .25 * (n + 3)
                                                           for n in range(4)], dtype=torch.float64))
    with pytest.raises(ValueError, match="time padding"):
        mf._pad_edges(x, 1, "reflect")


def test_up_conv_replicate_by_the_formula():
    """One gathered up conv (a Bandai tiny-size G with one level change) against the format's formula written as a
    plain loop: z[k] = sum_{t in [-1, T], 2t + u = k} W[u] x[t] (k in [-1, 2T+1], x[-1] := x[0], x[T] := x[T-1]),
    y[n] = .25 z[n-1] + .75 z[n] + .75 z[n+1] + .25 z[n+2]; checked through forward_gathered's trace."""
    G = _random_g("replicate").double()
    meta = _meta(G)
    t = G.export_tensors(torch.float64)
    wp = torch.randn(2, G.n_latent, 16, dtype=torch.float64, generator=torch.Generator().manual_seed(4))
    tr = {}
    with torch.no_grad():
        mf.forward_gathered(t, meta, wp, trace=tr)
    s = mf.layer_spec(meta, "convs.3")  # up conv into level 2
    x = (tr["convs.3.input"] * tr["convs.3.style"][:, :, None, None]).numpy()  # (B, C, Jc, T)
    W = t["convs.3.weight"].numpy()  # (E, U, O, C)
    B, C, _, T = x.shape
    O, Jf = s.out_channels, meta["levels"][2]["entities"]
    xe = lambda b, j, tt: x[b, :, j, min(max(tt, 0), T - 1)]  # noqa: E731
    z = np.zeros((B, O, Jf, 2 * T + 3))  # z[..., k + 1] = z[k]
    for e, (f, c) in enumerate(mf.edges(meta, s)):
        for b in range(B):
            for tt in range(-1, T + 1):
                for u in range(3):
                    k = 2 * tt + u
                    if -1 <= k <= 2 * T + 1:
                        z[b, :, f, k + 1] += W[e, u] @ xe(b, c, tt)
    y = np.stack([.25 * z[..., n] + .75 * z[..., n + 1] + .75 * z[..., n + 2] + .25 * z[..., n + 3]
                  for n in range(2 * T)], -1)
    err = _rel(tr["convs.3.pre_demod"], y)
    print(f"\nup conv, replicate: forward_gathered vs the loop formula {err:.1e}")
    assert err < 1e-13


@pytest.mark.parametrize("time_padding", ["replicate", "zeros"])
def test_forward_gathered_equals_nets_generator_float64(time_padding):
    """forward_gathered on the exported float64 tensors vs nets.Generator (random G, random biases, style mixing),
    float64: <= 1e-12 relative; replicate and zeros give clearly different motions."""
    G = _random_g(time_padding).double()
    meta = _meta(G)
    assert mf.time_padding(meta) == time_padding and ("time_padding" in meta) == (time_padding == "replicate")
    t = G.export_tensors(torch.float64)
    gen = torch.Generator().manual_seed(5)
    z = [torch.randn(3, 16, dtype=torch.float64, generator=gen) for _ in range(2)]
    with torch.no_grad():
        x, wp = G(z, inject_index=5, return_latents=True)
        y, subs = mf.forward_gathered(t, meta, wp)
        other = {k: v for k, v in meta.items() if k != "time_padding"}
        if time_padding == "zeros":
            other["time_padding"] = "replicate"
        y_other, _ = mf.forward_gathered(t, other, wp)
    err = _rel(y, x)
    diff = _rel(y_other, x)
    print(f"\n{time_padding}: forward_gathered vs nets.Generator (float64) {err:.1e}; the other padding {diff:.2f}")
    assert err < 1e-12 and diff > 0.05
    assert torch.equal(subs[-1], y)


def test_time_padding_metadata_and_versions():
    """make_meta: zeros -> no key, version 1 (the metadata of before); replicate -> key, version 4; check_model
    refuses the key in a version < 4 file and any value other than zeros/replicate; readers accept 1..4."""
    G0, G1 = _random_g("zeros"), _random_g("replicate")
    m0, m1 = _meta(G0), _meta(G1)
    assert "time_padding" not in m0 and m0["version"] == 1 and mf.content_version(m0) == 1
    assert m1["time_padding"] == "replicate" and m1["version"] == 4 and mf.content_version(m1) == 4
    assert {k: v for k, v in m1.items() if k not in ("version", "time_padding")} == \
        {k: v for k, v in m0.items() if k != "version"}
    kw = dict(name="test", joint_names=H.BANDAI_NAMES, parents=H.BANDAI_PARENTS,
              offsets=np.zeros((len(H.BANDAI_NAMES), 3)), offset_unit="cm", fps=30, foot_joints=["Foot_L", "Foot_R"],
              channels=[8, 4, 4, 4, 4], frames=FRAMES, mean=np.zeros((22, 4)), std=np.ones((22, 4)), provenance={},
              latent_dim=16, mapping_layers=2)
    assert mf.make_meta(**kw) == mf.make_meta(**kw, time_padding="zeros")
    with pytest.raises(mf.ModelFormatError, match=r"time_padding: expected one of \['zeros', 'replicate'\], "
                                                  r"found 'reflect'"):
        mf.make_meta(**kw, time_padding="reflect")
    t1 = {k: v.numpy() for k, v in G1.export_tensors().items()}
    assert mf.check_model(t1, m1) == [] and mf.check_model(t1, m0) == []

    def probs(**changes):
        m = json.loads(json.dumps(m1))
        for k, v in changes.items():
            if v is None:
                m.pop(k, None)
            else:
                m[k] = v
        return mf.check_model(t1, m)

    for v in (1, 2, 3):
        for tp in ("replicate", "zeros"):
            assert probs(version=v, time_padding=tp) == [
                f"metadata.time_padding: a version-{v} file cannot have the key 'time_padding' (found {tp!r}; write "
                "version 4, or omit the key for the default zero padding)"]
    assert probs(time_padding="zeros") == []  # version 4 with an explicit "zeros": valid (writers omit it)
    assert probs(time_padding=None) == []  # version 4 without the key: zeros, valid
    assert probs(time_padding="reflect") == [
        "metadata.time_padding: expected one of ['zeros', 'replicate'], found 'reflect'"]
    assert probs(time_padding=1) == ["metadata.time_padding: expected one of ['zeros', 'replicate'], found 1"]
    assert probs(version=5) == ["metadata.version: expected one of [1, 2, 3, 4], found 5"]
    bad = json.loads(json.dumps(m1))
    bad["time_padding"] = "reflect"
    with pytest.raises(mf.ModelFormatError, match="found 'reflect'"):
        mf.time_padding(bad)
    with pytest.raises(mf.ModelFormatError, match="found 'reflect'"):
        mf.forward_gathered(t1, bad, torch.zeros(1, 14, 16))
    with pytest.raises(mf.ModelFormatError, match="found 'reflect'"):
        nets.Generator.from_model(t1, bad)
    # an encoder or discriminator section keeps version 4 with the key (3 / 2 without)
    lv = _levels()
    E = nets.Encoder(lv, [8, 4, 4, 4, 4], FRAMES, latent=16, hidden=8)
    D = nets.Discriminator(lv, [8, 4, 4, 4, 4], FRAMES)
    e_t = {k: v.numpy() for k, v in E.export_tensors().items()}
    d_t = {k: v.numpy() for k, v in D.export_tensors().items()}
    for m, want in ((m1, (4, 4, 4)), (m0, (2, 3, 3))):
        t = {k: v.numpy() for k, v in (G1 if m is m1 else G0).export_tensors().items()}
        te, me = mf.with_encoder(t, m, e_t, E.meta_section())
        td, md = mf.with_discriminator(t, m, d_t, D.meta_section())
        ted, med = mf.with_discriminator(te, me, d_t, D.meta_section())
        assert (me["version"], md["version"], med["version"]) == want
        assert me.get("time_padding") == md.get("time_padding") == med.get("time_padding") == m.get("time_padding")
        assert mf.check_model(ted, med) == []


def test_export_file_load_round_trip_keeps_the_padding(tmp_path):
    """Generator -> export_tensors + make_meta -> write_model -> read_model -> Generator.from_model: the padding
    comes back (replicate: key + version 4; zeros: no key), the forward agrees (float32, <= 1e-5 relative), and
    train_encoder.load_generator builds the same G; the file's forward_gathered equals the G's."""
    from modi_py.train_encoder import load_generator
    for tp in ("replicate", "zeros"):
        G = _random_g(tp)
        p = str(tmp_path / f"{tp}.safetensors")
        mf.write_model(p, G.export_tensors(), _meta(G))
        t, m = mf.read_model(p)
        assert mf.check_model(t, m) == [] and m["version"] == (4 if tp == "replicate" else 1)
        assert m.get("time_padding") == ("replicate" if tp == "replicate" else None)
        with safe_open(p, framework="numpy") as f:
            assert ('"time_padding": "replicate"' in f.metadata()["modi"]) == (tp == "replicate")
        G2 = nets.Generator.from_model(t, m)
        G3 = load_generator(t, m)
        assert G2.time_padding == G3.time_padding == tp
        assert all(c.time_padding == tp for c in G2.modules() if isinstance(c, nets.EdgeConv))
        wp = torch.randn(2, G.n_latent, 16, generator=torch.Generator().manual_seed(6))
        with torch.no_grad():
            x, x2, x3 = G.synthesis(wp), G2.synthesis(wp), G3.synthesis(wp)
            y, _ = mf.forward_gathered(t, m, wp)
        errs = [_rel(v, x) for v in (x2, x3, y)]
        print(f"\n{tp}: file round trip vs G (from_model, load_generator, forward_gathered) float32: "
              + ", ".join(f"{e:.1e}" for e in errs))
        assert max(errs) <= 1e-5


def _trainer(tp: str):
    from test_train import synthetic_data, tiny_config
    from modi_py.train import Trainer
    cfg = tiny_config()
    cfg["time_padding"] = tp
    return Trainer(cfg, synthetic_data())


def test_trainer_export_compact_resume_and_export_model(tmp_path, capsys):
    """A replicate trainer checkpoint: `train.export` writes the key and version 4 (forward == G_ema); the compact
    checkpoint resumes with its model file and refuses one of the other padding; `export_model` (full and compact
    checkpoint, with a discriminator) writes version 4 and refuses a --generator-from of the other padding."""
    from modi_py import export_model as EM
    from modi_py.train import export, load_checkpoint, slim_checkpoint
    tr = _trainer("replicate")
    full = tr.state_dict()
    out = tmp_path / "rep.safetensors"
    export(full, out)
    t, m = mf.read_model(str(out))
    assert mf.check_model(t, m) == [] and m["version"] == 4 and m["time_padding"] == "replicate"
    assert m["provenance"]["config"]["time_padding"] == "replicate"
    z = torch.randn(2, 512, generator=torch.Generator().manual_seed(7))
    with torch.no_grad():
        y, _ = mf.forward_gathered(t, m, mf.make_wplus(mf.mapping(t, m, z), n_latent=m["n_latent"]))
        x = tr.G_ema([z])
    assert _rel(y, x) <= 1e-5
    # compact checkpoint: G_ema rebuilt from the file; a zero-padded file of the same step is refused
    torch.save(slim_checkpoint(full, str(out)), tmp_path / "slim.pt")
    tr2 = _trainer("replicate")
    tr2.load_state_dict(load_checkpoint(tmp_path / "slim.pt"))
    assert tr2.G_ema.time_padding == "replicate"
    tr0 = _trainer("zeros")
    out0 = tmp_path / "zeros.safetensors"
    export(tr0.state_dict(), out0)
    assert "time_padding" not in mf.read_model(str(out0))[1] and mf.read_model(str(out0))[1]["version"] == 1
    with pytest.raises(ValueError, match="pads time with 'zeros'.*the checkpoint's with 'replicate'"):
        _trainer("replicate").load_state_dict(load_checkpoint(tmp_path / "slim.pt"), str(out0))
    # export_model: full checkpoint (+ discriminator) and compact checkpoint
    ck_path = tmp_path / "ck.pt"
    torch.save(full, ck_path)
    o1, o2 = str(tmp_path / "o1.safetensors"), str(tmp_path / "o2.safetensors")
    EM.main(["--ckpt", str(ck_path), "--out", o1, "--discriminator"])
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    t1, m1 = mf.read_model(o1)
    assert info["version"] == 4 and m1["version"] == 4 and m1["time_padding"] == "replicate"
    assert mf.check_model(t1, m1) == []
    EM.main(["--ckpt", str(tmp_path / "slim.pt"), "--out", o2, "--discriminator", "--generator-from", str(out)])
    t2, m2 = mf.read_model(o2)
    assert m2["version"] == 4 and m2["time_padding"] == "replicate" and mf.check_model(t2, m2) == []
    assert all(np.array_equal(t2[k], t1[k]) for k in t1)
    g_t, g_m = EM.generator_section(load_checkpoint(tmp_path / "slim.pt"), "x", None, str(out))
    assert g_m["version"] == 4 and g_m["time_padding"] == "replicate"
    with pytest.raises(SystemExit, match="pads time with 'zeros'.*the checkpoint's with 'replicate'"):
        EM.main(["--ckpt", str(tmp_path / "slim.pt"), "--out", str(tmp_path / "x.safetensors"), "--discriminator",
                 "--generator-from", str(out0)])
    assert not os.path.exists(tmp_path / "x.safetensors")


# ---------------------------------------------------------------------------------------------------------------
# committed replicate goldens
# ---------------------------------------------------------------------------------------------------------------

TAG = MG.BANDAI_TINY_REPLICATE["tag"]


def _golden(golden_dir):
    t, meta = mf.read_model(os.path.join(golden_dir, f"model_{TAG}.safetensors"))
    fp = os.path.join(golden_dir, f"forward_{TAG}.safetensors")
    g = load_file(fp)
    g.update(load_file(os.path.join(golden_dir, f"forward_{TAG}_layers.safetensors")))
    with safe_open(fp, framework="numpy") as f:
        md = json.loads(f.metadata()["golden"])
    return t, meta, g, md


def test_replicate_golden_reproduces_with_our_format(golden_dir):
    """forward_gathered on the committed replicate model vs its nets.Generator float64 golden: every golden tensor
    (output, rows, sub-motions, per-layer style/input/pre_demod/output, skips, truncation, mixing), float64 and
    float32; the same tensors with zero padding (key removed) miss the output by far."""
    from modi_py import rng
    t, meta, g, md = _golden(golden_dir)
    assert mf.check_model(t, meta) == [] and meta["version"] == 4 and meta["time_padding"] == "replicate"
    assert md["time_padding"] == "replicate" and md["model"] == f"model_{TAG}.safetensors"
    assert meta["name"] == f"golden-{TAG}"
    assert [lv["channels"] for lv in meta["levels"]] == [8, 4, 4, 4, 2] and meta["latent_dim"] == 64
    for name in (f"model_{TAG}.safetensors", f"forward_{TAG}.safetensors", f"forward_{TAG}_layers.safetensors"):
        assert os.path.getsize(os.path.join(golden_dir, name)) < 1 << 20, name
    # the same names and shapes as the zero-padded bandai_tiny forward goldens
    ref = load_file(os.path.join(golden_dir, "forward_bandai_tiny.safetensors"))
    ref.update(load_file(os.path.join(golden_dir, "forward_bandai_tiny_layers.safetensors")))
    assert set(g) == set(ref) and all(g[k].shape == ref[k].shape for k in g)
    assert np.array_equal(g["z"], rng.z_for_seeds(7, 3, 64)) and np.array_equal(g["z"], ref["z"])
    n = meta["n_latent"]
    assert len({g["rows.wplus"][b, r].tobytes() for b in range(3) for r in range(n)}) == 3 * n
    errs = {}
    for dtype in (torch.float64, torch.float32):
        tr, tr_rows = {}, {}
        with torch.no_grad():
            z = torch.from_numpy(g["z"]).to(dtype)
            w = mf.mapping(t, meta, z)
            out, _ = mf.forward_gathered(t, meta, torch.from_numpy(g["wplus"]).to(dtype), trace=tr)
            r_out, subs = mf.forward_gathered(t, meta, torch.from_numpy(g["rows.wplus"]).to(dtype), trace=tr_rows)
            ml = mf.mean_latent(t, meta, torch.from_numpy(rng.z_for_seeds(1000, 256, 64)).to(dtype))
            t_out, _ = mf.forward_gathered(t, meta, mf.make_wplus(w, psi=float(g["trunc.psi"][0]), mean_latent=ml))
            w2 = mf.mapping(t, meta, torch.from_numpy(g["mix.z2"]).to(dtype))
            m_out, _ = mf.forward_gathered(t, meta, mf.make_wplus(w, w2, inject_index=int(g["mix.inject_index"][0])))
        pairs = {"w": w, "output": out, "rows.output": r_out, "trunc.mean_latent": ml, "trunc.output": t_out,
                 "mix.output": m_out, **{f"rows.sub.{l}": s for l, s in enumerate(subs)}, **tr}
        assert set(tr) == {k for k in g if k.split(".")[0] in ("conv1", "convs", "to_motion", "skip_in")}
        e = {k: _rel(v, g[k]) for k, v in pairs.items()}
        errs[str(dtype)] = e
        worst = max(e, key=e.get)
        print(f"\n{TAG} {dtype}: max error relative to max(1, max |golden|) over {len(e)} tensors {e[worst]:.1e} "
              f"({worst}); output {e['output']:.1e}, rows.output {e['rows.output']:.1e}")
        assert max(e.values()) <= (1e-6 if dtype == torch.float64 else 1e-5), worst
    # zero padding (the same tensors without the key, version 1) does not reproduce the replicate golden
    zm = {k: v for k, v in meta.items() if k != "time_padding"}
    zm["version"] = mf.content_version(zm)
    assert zm["version"] == 1 and mf.check_model(t, zm) == []
    with torch.no_grad():
        z_out, _ = mf.forward_gathered(t, zm, torch.from_numpy(g["wplus"]).double())
        z_nets = nets.Generator.from_model(t, zm).double()
        z_nets.load_export_tensors(t)
        zn_out = z_nets.synthesis(torch.from_numpy(g["wplus"]).double())
    diff = _rel(z_out, g["output"])
    print(f"zero padding vs the replicate golden output: {diff:.2f} (relative to max |output| "
          f"{np.abs(g['output']).max():.1f}); nets zeros vs gathered zeros {_rel(zn_out, z_out.numpy()):.1e}")
    assert diff > 0.1 and _rel(zn_out, z_out.numpy()) < 1e-12


def test_replicate_goldens_up_to_date(golden_dir, tmp_path):
    """make_goldens.write_nets_case still writes the committed replicate files (metadata equal, every tensor to
    1e-6 relative), and the regenerated model file is byte-identical."""
    s = MG.write_nets_case(MG.BANDAI_TINY_REPLICATE, str(tmp_path))
    print(f"\nwrite_nets_case: {s['gathered_vs_nets_rel']}")
    assert s["gathered_vs_nets_rel"]["float64 values"] < 1e-12
    assert s["gathered_vs_nets_rel"]["zero padding vs golden"] > 0.1
    t_new, m_new, g_new, md_new = _golden(str(tmp_path))
    t_old, m_old, g_old, md_old = _golden(golden_dir)
    assert m_new == m_old and md_new == md_old
    assert set(t_new) == set(t_old) and set(g_new) == set(g_old)
    for a, b in ((t_new, t_old), (g_new, g_old)):
        for k in a:
            assert np.abs(a[k] - b[k]).max() <= 1e-6 * max(1.0, np.abs(b[k]).max()), k
    with open(os.path.join(golden_dir, f"model_{TAG}.safetensors"), "rb") as f1, \
            open(tmp_path / f"model_{TAG}.safetensors", "rb") as f2:
        assert f1.read() == f2.read()
