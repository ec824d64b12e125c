"""Tests of the reference side: hierarchy (vs the verified Jasper table of spec §1.4-1.5), RNG (vs published
SplitMix64 values), model format round trip, and official dense forward == our gathered forward."""

import json
import math
import os

import numpy as np
import pytest

from modi_py import hierarchy as H
from modi_py import rng

# ---------------------------------------------------------------------------------------------------------------
# hierarchy
# ---------------------------------------------------------------------------------------------------------------

# spec §1.4 "Jasper result [verified]": pool map in row L = children at level L+1 (coarse -> finer level)
JASPER_TABLE = {
    "entities": [4, 5, 10, 12, 23],
    "parents": [[-1, 0], [-1, 0, 1], [-1, 0, 1, 1, 1, 0, 0], [-1, 0, 1, 1, 3, 1, 5, 0, 0], H.JASPER_PARENTS],
    "pool_rows": [
        {0: [0], 1: [1, 2], 2: [3], 3: [4]},
        {0: [0], 1: [1, 5, 6], 2: [2, 3, 4], 3: [7], 4: [8]},
        {0: [0], 1: [1], 2: [2], 3: [3, 4], 4: [5, 6], 5: [7], 6: [8], 7: [9], 8: [10], 9: [11]},
        {0: [0], 1: [1, 2, 3], 2: [4, 5], 3: [6, 7], 4: [8, 9], 5: [10, 11], 6: [12, 13], 7: [14, 15, 16],
         8: [17, 18, 19], 9: [20], 10: [21], 11: [22]},
    ],
    "feet": [[1], [1], [5, 6], [7, 8], [16, 19]],
}



# float32 forwards of ~18 layers accumulate in an order that depends on the instruction set (AVX-512 vs AVX2 kernels
# of the BLAS / oneDNN), so network outputs are compared relative to the output scale, as the README's parity table
# states: max |a - b| / max |b| <= F32_NET_REL (measured: <= 8e-6 on Intel AVX-512 and AMD AVX2 machines).
F32_NET_REL = 2e-5


def rel_err(a, b) -> float:
    """max |a - b| / max(max |b|, 1): the error relative to the output scale."""
    a, b = torch.as_tensor(a), torch.as_tensor(b)
    return float((a - b).abs().max() / max(float(b.abs().max()), 1.0))

def _chain(j, p, c, extra=()):
    return [j, p] + ([c] if c is not None else []) + list(extra)


# spec §1.5, finest level
JASPER_NEIGHBOURS_FINE = {
    0: [0, 1, 14, 17, 20], 1: [1, 0, 2, 20], 2: [2, 1, 3], 3: [3, 2, 4, 6, 10], 4: [4, 3, 5], 5: [5, 4],
    6: _chain(6, 3, 7), 7: _chain(7, 6, 8), 8: _chain(8, 7, 9), 9: [9, 8],
    10: _chain(10, 3, 11), 11: _chain(11, 10, 12), 12: _chain(12, 11, 13), 13: [13, 12],
    14: [14, 0, 15, 20], 15: [15, 14, 16], 16: [16, 15, 21], 17: [17, 0, 18, 20], 18: [18, 17, 19],
    19: [19, 18, 22], 20: [20, 0, 1, 14, 17], 21: [21, 16], 22: [22, 19],
}


def test_jasper_hierarchy_matches_verified_table():
    levels = H.build_hierarchy(H.JASPER_PARENTS, H.JASPER_FEET)
    assert len(levels) == 5
    assert [lv.entities for lv in levels] == JASPER_TABLE["entities"]
    assert [lv.skeletal_parents for lv in levels] == JASPER_TABLE["parents"]
    assert [lv.foot_entities for lv in levels] == JASPER_TABLE["feet"]
    assert levels[0].pool is None
    for l in range(1, 5):
        row = JASPER_TABLE["pool_rows"][l - 1]
        assert levels[l].pool == [row[c] for c in range(len(row))], f"pool of level {l}"
        assert len(levels[l].pool) == levels[l - 1].entities
    # level 2: the second fine contact (9) has no coarse parent
    covered = {f for g in levels[2].pool for f in g}
    assert covered == set(range(10)) - {9}
    for lv in levels:
        g = len(lv.skeletal_parents)
        assert lv.global_position_entity == g
        assert lv.contact_entities == [g + 1 + k for k in range(len(lv.foot_entities))]


def test_jasper_neighbours():
    levels = H.build_hierarchy(H.JASPER_PARENTS, H.JASPER_FEET)
    assert levels[0].neighbours == [[0, 1, 2], [1, 0, 2, 3], [2, 0, 1], [3, 1]]
    assert levels[-1].neighbours == [JASPER_NEIGHBOURS_FINE[j] for j in range(23)]
    for lv in levels:  # symmetric, self first, no duplicates
        for j, nb in enumerate(lv.neighbours):
            assert nb[0] == j and len(set(nb)) == len(nb)
            for i in nb:
                assert j in lv.neighbours[i]


def test_feet_order_and_validation():
    a = H.build_hierarchy(H.JASPER_PARENTS, [19, 16])
    b = H.build_hierarchy(H.JASPER_PARENTS, [16, 19])
    assert a == b
    with pytest.raises(ValueError, match=r"parents\[3\] = 5"):
        H.build_hierarchy([-1, 0, 1, 5, 2, 2], [])
    with pytest.raises(ValueError, match="foot entity 30"):
        H.build_hierarchy(H.JASPER_PARENTS, [30])
    with pytest.raises(ValueError, match="parents\\[0\\] must be -1"):
        H.build_hierarchy([0, 0], [])


def test_bandai_hierarchy():
    levels = H.build_hierarchy(H.BANDAI_PARENTS, H.BANDAI_FEET)
    assert len(H.BANDAI_NAMES) == len(H.BANDAI_PARENTS) == 19
    assert [lv.entities for lv in levels] == [4, 5, 10, 12, 22]
    fine = levels[-1]
    assert fine.foot_entities == [15, 18]
    assert fine.contact_entities == [20, 21]
    # finest pooling: spine+chest, neck+head, shoulder+upper arm, lower arm+hand (x2), legs as triples
    assert fine.pool == [[0], [1, 2], [3, 4], [5, 6], [7, 8], [9, 10], [11, 12], [13, 14, 15], [16, 17, 18],
                         [19], [20], [21]]
    assert levels[3].skeletal_parents == [-1, 0, 1, 1, 3, 1, 5, 0, 0]


def test_hierarchy_goldens_up_to_date(golden_dir):
    for tag, names, parents, feet in (("jasper", H.JASPER_NAMES, H.JASPER_PARENTS, H.JASPER_FEET),
                                      ("bandai", H.BANDAI_NAMES, H.BANDAI_PARENTS, H.BANDAI_FEET)):
        with open(os.path.join(golden_dir, f"hierarchy_{tag}.json")) as f:
            assert json.load(f) == H.hierarchy_golden(names, parents, feet), tag


def test_unpool_matrix_rows():
    levels = H.build_hierarchy(H.JASPER_PARENTS, H.JASPER_FEET)
    m = np.array(H.unpool_matrix(levels[2], levels[1].entities))
    assert m.shape == (10, 5)
    assert np.allclose(m[9], 0)  # uncovered contact
    assert np.allclose(m[:9].sum(1), 1)


def test_single_chain_and_star_skeletons():
    # a pure chain of 6 joints pools 5 edges as (2, 3) -> 2 coarse edges + root
    levels = H.build_hierarchy([-1, 0, 1, 2, 3, 4], [5])
    assert levels[-2].skeletal_parents == [-1, 0, 1]
    assert levels[-1].pool[:3] == [[0], [1, 2], [3, 4, 5]]
    # a star (no degree-1 joint): all edges of the root merge into one
    levels = H.build_hierarchy([-1, 0, 0, 0], [])
    assert [lv.skeletal_parents for lv in levels] == [[-1, 0], [-1, 0, 0, 0]]
    assert levels[1].pool == [[0], [1, 2, 3], [4]]


# ---------------------------------------------------------------------------------------------------------------
# rng
# ---------------------------------------------------------------------------------------------------------------

def test_splitmix64_known_values():
    # published SplitMix64 outputs for seed 0 (e.g. the reference C implementation by S. Vigna)
    g = rng.SplitMix64(0)
    assert [g.next_u64() for _ in range(3)] == [0xE220A8397B1DCDAF, 0x6E789E6AA1B965F4, 0x06C45D188009454F]


def test_normal_z_box_muller_by_hand():
    g = rng.SplitMix64(42)
    a, b = g.next_u64(), g.next_u64()
    u1 = ((a >> 11) + 1) / 2 ** 53
    u2 = (b >> 11) / 2 ** 53
    n0 = math.sqrt(-2 * math.log(u1)) * math.cos(2 * math.pi * u2)
    z = rng.normal_z(42, 512)
    assert z.dtype == np.float32 and z.shape == (512,)
    assert z[0] == np.float32(n0)
    rows = rng.z_for_seeds(41, 3, 512)
    assert np.array_equal(rows[1], z)
    big = rng.z_for_seeds(0, 64, 512)
    assert abs(big.mean()) < 0.02 and abs(big.std() - 1) < 0.02


def test_rng_golden_up_to_date(golden_dir):
    with open(os.path.join(golden_dir, "rng.json")) as f:
        assert json.load(f) == rng.rng_golden()


# ---------------------------------------------------------------------------------------------------------------
# model format + official dense reference vs our gathered forward
# ---------------------------------------------------------------------------------------------------------------

torch = pytest.importorskip("torch")
from modi_py import model_format as mf  # noqa: E402
from modi_py import reference as R  # noqa: E402

SMALL = [16, 8, 8, 8, 4]


def _convert(g, parents=H.JASPER_PARENTS, names=H.JASPER_NAMES, offsets=H.JASPER_OFFSETS_CM,
             feet=("LeftFoot", "RightFoot"), dtype=np.float32, seed=0):
    J = g.levels[-1].entities
    rs = np.random.RandomState(seed)
    return R.official_to_modi(g.state_dict(), joint_names=names, parents=parents, offsets=offsets,
                              offset_unit="cm", foot_joints=list(feet), mean=rs.randn(J, 4),
                              std=rs.rand(J, 4) + 0.5, provenance={"source": "test"}, dtype=dtype)


def _model(channels, seed=0):
    torch.manual_seed(seed)
    return R.perturb_(R.OfficialGenerator(H.JASPER_PARENTS, H.JASPER_FEET, channels), seed + 1)


def test_official_state_dict_keys_and_shapes():
    g = R.OfficialGenerator(H.JASPER_PARENTS, H.JASPER_FEET)
    sd = g.state_dict()
    assert len(sd) == 137  # spec §5.2
    expect = {
        "style.1.weight": (512, 512), "style.8.bias": (512,), "input.input": (1, 256, 4, 4),
        "conv1.conv.weight": (1, 256, 256, 4, 4, 3), "conv1.conv.mask": (1, 256, 256, 4, 4, 3),
        "conv1.conv.scale": (1, 1, 1, 4, 1, 1), "conv1.conv.modulation.weight": (256, 512),
        "conv1.conv.modulation.bias": (256,), "conv1.activate.bias": (256,),
        "to_xyz1.bias": (1, 4, 1, 1), "to_xyz1.conv.weight": (1, 4, 256, 4, 4, 1),
        "convs.0.conv.weight": (1, 128, 256, 4, 5, 3), "convs.0.conv.blur.kernel": (1, 4),
        "convs.1.conv.weight": (1, 128, 128, 5, 5, 3), "convs.3.conv.weight": (1, 64, 128, 5, 10, 3),
        "convs.6.conv.weight": (1, 64, 64, 10, 12, 3), "convs.9.conv.weight": (1, 32, 64, 12, 23, 3),
        "convs.11.conv.weight": (1, 32, 32, 23, 23, 3), "convs.9.conv.scale": (1, 1, 1, 12, 1, 1),
        "to_xyzs.0.skeleton_unpool.weight": (5, 4), "to_xyzs.3.skeleton_unpool.weight": (23, 12),
        "to_xyzs.3.conv.weight": (1, 4, 32, 23, 23, 1), "to_xyzs.2.upsample.kernel": (1, 4),
        "to_xyzs.3.conv.modulation.weight": (32, 512),
    }
    for k, shp in expect.items():
        assert tuple(sd[k].shape) == shp, k
    assert torch.allclose(sd["convs.0.conv.blur.kernel"], torch.tensor([[.25, .75, .75, .25]]))
    # modulation bias initialised to 1, scale = 1/sqrt(C * |neighbours| * U)
    assert torch.all(sd["conv1.conv.modulation.bias"] == 1)
    nb0 = [3, 4, 3, 2]
    assert torch.allclose(sd["conv1.conv.scale"].flatten(), torch.tensor([1 / math.sqrt(256 * n * 3) for n in nb0]))
    # up conv scale is per coarse input entity: 1/sqrt(C * |pool group| * U)
    pools = [len(p) for p in g.levels[4].pool]
    assert torch.allclose(sd["convs.9.conv.scale"].flatten(), torch.tensor([1 / math.sqrt(64 * n * 3) for n in pools]))
    assert sd["to_xyzs.1.skeleton_unpool.weight"][9].abs().sum() == 0  # uncovered contact


@pytest.mark.parametrize("channels", [SMALL, R.OFFICIAL_CHANNELS], ids=["small", "official"])
def test_dense_official_equals_gathered_fp32(channels):
    g = _model(channels)
    tensors, meta = _convert(g)
    z = torch.randn(3, 512, generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        ref, wp = g([z], return_sub_motions=True)
        w = mf.mapping(tensors, meta, z)
        out, subs = mf.forward_gathered(tensors, meta, wp)
    err_w = (w - wp[:, 0]).abs().max().item()
    err = (out - ref[-1]).abs().max().item()
    scale = ref[-1].abs().max().item()
    print(f"\nchannels {channels}: fp32 |w err| {err_w:.2e}, |output err| {err:.2e} (max |output| {scale:.1f})")
    assert err_w <= 1e-5
    assert rel_err(out, ref[-1]) <= F32_NET_REL
    for a, b in zip(subs, ref):
        assert a.shape == b.shape and rel_err(a, b) <= F32_NET_REL


@pytest.mark.parametrize("skeleton", ["jasper", "bandai"])
def test_conv3fast_path_equals_conv3_path(skeleton):
    """The official `--conv3fast` conv2d path (the baseline `modi bench` times) computes what `--conv3` does, on
    every sub-motion, with truncation and style mixing (spec §3.0: same parameters, outputs equal)."""
    torch.manual_seed(3)
    if skeleton == "jasper":
        g = R.OfficialGenerator(H.JASPER_PARENTS, H.JASPER_FEET, R.OFFICIAL_CHANNELS)
    else:
        g = R.OfficialGenerator(H.BANDAI_PARENTS, H.BANDAI_FEET, SMALL)
    R.perturb_(g, 4).eval()
    gen = torch.Generator().manual_seed(11)
    z1, z2, zm = (torch.randn(n, 512, generator=gen) for n in (3, 3, 64))
    with torch.no_grad():
        m = g.mean_latent(zm)
        runs = {}
        for fast in (False, True):
            g.set_fast(fast)
            plain, _ = g([z1], return_sub_motions=True)
            mixed, _ = g([z1, z2], inject_index=5, truncation=0.7, truncation_latent=m)
            runs[fast] = plain + [mixed]
    worst = max(rel_err(b, a) for a, b in zip(runs[False], runs[True]))
    print(f"\n{skeleton}: --conv3fast vs --conv3, worst relative error {worst:.2e} over {len(runs[True])} outputs")
    assert all(a.shape == b.shape for a, b in zip(runs[False], runs[True]))
    assert worst <= F32_NET_REL


def test_dense_official_equals_gathered_fp64_per_layer():
    g = _model(SMALL, seed=3).double()
    tensors, meta = _convert(g, dtype=np.float64)
    z = torch.randn(2, 512, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    tr_ref, tr_ours = {}, {}
    with torch.no_grad():
        ref, wp = g([z], trace=tr_ref)
        out, _ = mf.forward_gathered(tensors, meta, wp, trace=tr_ours)
    assert set(tr_ref) == set(tr_ours)
    worst = max((tr_ref[k] - tr_ours[k]).abs().max().item() for k in tr_ref)
    err = (out - ref).abs().max().item()
    print(f"\nfp64 per-layer worst {worst:.2e}, output {err:.2e}")
    assert worst <= 1e-9 and err <= 1e-9
    names = {s.name for s in mf.layer_specs(meta)}
    for n in names:
        assert f"{n}.style" in tr_ours and f"{n}.output" in tr_ours
    assert tr_ours["convs.0.pre_demod"].shape == (2, 8, 5, 8)
    assert "skip_in.4" in tr_ours and tr_ours["skip_in.4"].shape == (2, 4, 12, 32)


def test_dead_wplus_rows():
    g = _model(SMALL, seed=4)
    tensors, meta = _convert(g)
    wp = torch.randn(2, 14, 512, generator=torch.Generator().manual_seed(2))
    wp2 = wp.clone()
    wp2[:, [3, 6, 9, 12]] = torch.randn(2, 4, 512) * 10
    with torch.no_grad():
        a, _ = g([wp], input_is_latent=True)
        b, _ = g([wp2], input_is_latent=True)
        c, _ = mf.forward_gathered(tensors, meta, wp)
        d, _ = mf.forward_gathered(tensors, meta, wp2)
        wp3 = wp.clone()
        wp3[:, 13] += 1
        e, _ = mf.forward_gathered(tensors, meta, wp3)
    assert torch.equal(a, b) and torch.equal(c, d)
    assert (c - e).abs().max() > 1e-3  # a live row does matter
    assert {s.row for s in mf.layer_specs(meta)} == set(range(14)) - {3, 6, 9, 12}


def test_truncation_and_mixing_match_official():
    g = _model(SMALL, seed=6)
    tensors, meta = _convert(g)
    gen = torch.Generator().manual_seed(9)
    z1, z2, zm = torch.randn(3, 512, generator=gen), torch.randn(3, 512, generator=gen), torch.randn(64, 512, generator=gen)
    with torch.no_grad():
        m_ref = g.mean_latent(zm)
        m = mf.mean_latent(tensors, meta, zm)
        assert (m - m_ref[0]).abs().max() < 1e-5
        ref, _ = g([z1], truncation=0.7, truncation_latent=m_ref)
        ours, _ = mf.forward_gathered(tensors, meta, mf.make_wplus(mf.mapping(tensors, meta, z1), psi=0.7,
                                                                    mean_latent=m))
        print(f"\ntruncation: relative error {rel_err(ours, ref):.2e} (max |output| {ref.abs().max():.1f})")
        assert rel_err(ours, ref) <= F32_NET_REL
        ref, wl = g([z1, z2], inject_index=5)
        wp = mf.make_wplus(mf.mapping(tensors, meta, z1), mf.mapping(tensors, meta, z2), inject_index=5)
        assert (wp - wl).abs().max() < 1e-5
        ours, _ = mf.forward_gathered(tensors, meta, wp)
        print(f"mixing: relative error {rel_err(ours, ref):.2e} (max |output| {ref.abs().max():.1f})")
        assert rel_err(ours, ref) <= F32_NET_REL
    with pytest.raises(ValueError, match="inject_index"):
        mf.make_wplus(z1, z2, inject_index=14)


def test_model_file_round_trip_and_checks(tmp_path):
    g = _model(SMALL, seed=7)
    tensors, meta = _convert(g)
    p = str(tmp_path / "m.safetensors")
    mf.write_model(p, tensors, meta)
    t2, m2 = mf.read_model(p)
    assert m2 == meta and set(t2) == set(tensors)
    assert all(np.array_equal(t2[k], tensors[k]) for k in tensors)
    assert mf.check_model(t2, m2) == []
    assert [os.path.basename(f) for f in os.listdir(tmp_path)] == ["m.safetensors"]  # no temp file left
    # edge lists
    assert len(mf.edges(meta, "conv1")) == sum(len(n) for n in meta["levels"][0]["neighbours"])
    assert mf.edges(meta, "convs.3")[-1] == (8, 4)  # level-2 contact 9 has no coarse parent
    assert (9, 4) not in mf.edges(meta, "convs.3")
    assert t2["convs.3.weight"].shape == (len(mf.edges(meta, "convs.3")), 3, 8, 8)
    # problems are all reported
    bad = dict(t2)
    bad["conv1.weight"] = bad["conv1.weight"][:3]
    del bad["const"]
    bad_meta = json.loads(json.dumps(m2))
    bad_meta["levels"][2]["neighbours"][0] = [0]
    probs = mf.check_model(bad, bad_meta)
    assert any("levels[2].neighbours" in s for s in probs)
    bad_meta = json.loads(json.dumps(m2))
    probs = mf.check_model(bad, bad_meta)
    assert any("'const': missing" in s for s in probs)
    assert any("'conv1.weight': expected shape (12, 3, 16, 16), found (3, 3, 16, 16)" in s for s in probs)
    with pytest.raises(mf.ModelFormatError, match="must be float32"):
        mf.write_model(p, {"x": np.zeros(3)}, meta)


def test_bandai_topology_parity():
    torch.manual_seed(11)
    g = R.perturb_(R.OfficialGenerator(H.BANDAI_PARENTS, H.BANDAI_FEET, [8, 8, 4, 4, 4]), 12)
    tensors, meta = _convert(g, parents=H.BANDAI_PARENTS, names=H.BANDAI_NAMES, offsets=np.ones((19, 3)),
                             feet=("Foot_L", "Foot_R"))
    wp = torch.randn(2, 14, 512, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        a, _ = g([wp], input_is_latent=True)
        b, _ = mf.forward_gathered(tensors, meta, wp)
    assert a.shape == (2, 4, 22, 64)
    assert rel_err(b, a) <= F32_NET_REL


# ---------------------------------------------------------------------------------------------------------------
# committed goldens
# ---------------------------------------------------------------------------------------------------------------

from safetensors.numpy import load_file  # noqa: E402

from modi_py import make_goldens as MG  # noqa: E402


def _golden(golden_dir, tag):
    t, meta = mf.read_model(os.path.join(golden_dir, f"model_{tag}.safetensors"))
    g = load_file(os.path.join(golden_dir, f"forward_{tag}.safetensors"))
    g.update(load_file(os.path.join(golden_dir, f"forward_{tag}_layers.safetensors")))
    return t, meta, g


@pytest.mark.parametrize("tag", ["small", "bandai_tiny"])
def test_goldens_reproduce_with_our_format(golden_dir, tag):
    t, meta, g = _golden(golden_dir, tag)
    assert mf.check_model(t, meta) == []
    for name in os.listdir(golden_dir):
        assert os.path.getsize(os.path.join(golden_dir, name)) < 1 << 20, name
    z = torch.from_numpy(g["z"])
    assert np.array_equal(g["z"], rng.z_for_seeds(7, 3, meta["latent_dim"]))
    trace = {}
    with torch.no_grad():
        w = mf.mapping(t, meta, z)
        out, subs = mf.forward_gathered(t, meta, torch.from_numpy(g["wplus"]), trace=trace)
        tr = mf.make_wplus(w, psi=float(g["trunc.psi"][0]), mean_latent=torch.from_numpy(g["trunc.mean_latent"]))
        t_out, _ = mf.forward_gathered(t, meta, tr)
        w2 = mf.mapping(t, meta, torch.from_numpy(g["mix.z2"]))
        m_out, _ = mf.forward_gathered(t, meta, mf.make_wplus(w, w2, inject_index=int(g["mix.inject_index"][0])))
    pairs = {"w": (w, g["w"]), "output": (out, g["output"]), "trunc": (t_out, g["trunc.output"]),
             "mix": (m_out, g["mix.output"])}
    errs = {k: float(np.abs(a.numpy() - b).max()) for k, (a, b) in pairs.items()}
    print(f"\n{tag}: fp32 max abs errors vs golden {errs}")
    for k, (a, b) in pairs.items():  # relative to the tensor's magnitude (outputs reach ~20)
        assert errs[k] <= 1e-5 * max(1.0, float(np.abs(b).max())), k
    assert set(trace) == {k for k in g if k.split(".")[0] in ("conv1", "convs", "to_motion", "skip_in")}
    for k, v in trace.items():
        assert v.shape == g[k].shape, k
        assert np.abs(v.numpy() - g[k]).max() <= 1e-4 * max(1.0, np.abs(g[k]).max()), k
    assert np.array_equal(g["output"], g["to_motion.4.output"])
    assert meta["name"] == f"golden-{tag}"


@pytest.mark.parametrize("cfg", [MG.SMALL, MG.BANDAI_TINY], ids=["small", "bandai_tiny"])
def test_goldens_up_to_date(golden_dir, tmp_path, cfg):
    MG.write_case(cfg, str(tmp_path))
    tag = cfg["tag"]
    t_new, m_new, g_new = _golden(str(tmp_path), tag)
    t_old, m_old, g_old = _golden(golden_dir, tag)
    assert m_new == m_old
    assert set(t_new) == set(t_old) and set(g_new) == set(g_old)
    for a, b in ((t_new, t_old), (g_new, g_old)):
        for k in a:
            assert np.abs(a[k] - b[k]).max() <= 1e-6 * max(1.0, np.abs(b[k]).max()), k


def test_fir_and_demod_by_hand():
    # transposed-conv blur: y[n] = .25 z[n-1] + .75 z[n] + .75 z[n+1] + .25 z[n+2], length 2T+1 -> 2T
    z = torch.zeros(1, 1, 9, dtype=torch.float64)
    z[..., 4] = 1.0
    y = R.Blur()(z)
    assert y.shape[-1] == 8
    assert torch.allclose(y[0, 0], torch.tensor([0, 0, .25, .75, .75, .25, 0, 0], dtype=torch.float64))
    assert torch.allclose(mf._blur_after_transposed(z), y)
    # skip upsample: u[2t] = .25 x[t-1] + .75 x[t], u[2t+1] = .75 x[t] + .25 x[t+1]
    x = torch.tensor([[[1.0, 2.0, 4.0]]], dtype=torch.float64)
    u = R.Upsample()(x)
    want = [.75 * 1, .75 * 1 + .25 * 2, .25 * 1 + .75 * 2, .75 * 2 + .25 * 4, .25 * 2 + .75 * 4, .75 * 4]
    assert torch.allclose(u[0, 0], torch.tensor(want, dtype=torch.float64))
    assert torch.allclose(mf._upsample_time(x), u)
    # data demod: every (b, o) map of a keep conv has unbiased std 1 over (J, T) before the bias
    g = _model(SMALL, seed=8).double()
    tr = {}
    with torch.no_grad():
        g([torch.randn(2, 512, dtype=torch.float64)], trace=tr)
        pre = tr["convs.4.pre_demod"]
        y = pre / pre.std((2, 3), keepdim=True)
        assert torch.allclose(y.std((2, 3), unbiased=True), torch.ones(2, 8, dtype=torch.float64))
        bias = g.convs[4].activate.bias
        assert torch.allclose(torch.nn.functional.leaky_relu(y + bias.view(1, -1, 1, 1), 0.2) * math.sqrt(2),
                              tr["convs.4.output"])
