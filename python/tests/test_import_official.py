"""Tests of python/modi_py/import_official.py on official-format checkpoints written by official_ckpt.py.

Round trip (zip and legacy serialisation, run standalone from a temp dir like the Rust CLI does): the imported
file's forward (model_format.forward_gathered, float64 on the float32 file) equals the official dense reference
forward (float64) to <= 1e-5. Rejections: missing key, wrong shape, unsupported args, wrong topology, missing
foot, missing torch; the messages are checked and no output file is left behind.
"""

import copy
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
from modi_py import model_format as mf  # noqa: E402
from modi_py import official_ckpt as oc  # noqa: E402
from modi_py import reference as R  # noqa: E402

SMALL = [16, 8, 8, 8, 4]
SCRIPT = IO.__file__


@pytest.fixture(scope="module")
def official(tmp_path_factory):
    d = tmp_path_factory.mktemp("official")
    ckpt, g_ema = oc.make_official_checkpoint(channels=SMALL, seed=21)
    zip_p, legacy_p = str(d / "079999.pt"), str(d / "legacy.pt")
    oc.write_official_checkpoint(zip_p, ckpt=ckpt)
    oc.write_official_checkpoint(legacy_p, ckpt=ckpt, legacy=True)
    data = str(d / "edge_rot_data.npy")
    oc.write_edge_rot_data(data, mixamo_prefix=True, quaternion_objects=True)
    return {"dir": d, "ckpt": ckpt, "g_ema": g_ema, "zip": zip_p, "legacy": legacy_p, "data": data}


_run_standalone = run_importer_standalone


@pytest.mark.parametrize("which", ["zip", "legacy"])
def test_round_trip_matches_official_dense_forward(official, tmp_path, which):
    out = str(tmp_path / "model.safetensors")
    r = _run_standalone(tmp_path, "--ckpt", official[which], "--data", official["data"], "--out", out,
                        "--fps", "30", "--name", "jasper-test")
    assert r.returncode == 0, r.stderr
    tensors, meta = mf.read_model(out)
    assert mf.check_model(tensors, meta) == []
    assert meta["name"] == "jasper-test"
    assert meta["skeleton"]["joint_names"] == H.JASPER_NAMES  # mixamorig: stripped
    assert meta["skeleton"]["foot_joints"] == ["LeftFoot", "RightFoot"]
    assert np.allclose(meta["skeleton"]["offsets"], H.JASPER_OFFSETS_CM)
    assert meta["provenance"]["iterations"] == (79999 if which == "zip" else 0)
    mean = official["ckpt"]["mean_joints"][0, :, :, 0]
    assert np.array_equal(np.array(meta["normalisation"]["mean"]), mean)
    assert np.array_equal(np.array(meta["normalisation"]["std"]), official["ckpt"]["std_joints"][0, :, :, 0])
    # same tensors and metadata as the in-package converter
    t_ref, m_ref = R.official_to_modi(
        official["ckpt"]["g_ema"], joint_names=H.JASPER_NAMES, parents=H.JASPER_PARENTS,
        offsets=H.JASPER_OFFSETS_CM, offset_unit="cm", foot_joints=["LeftFoot", "RightFoot"], mean=mean,
        std=official["ckpt"]["std_joints"][0, :, :, 0], provenance=meta["provenance"], name="jasper-test")
    assert m_ref == meta
    assert set(t_ref) == set(tensors)
    assert max(np.abs(t_ref[k] - tensors[k]).max() for k in tensors) <= 1e-7
    # forward parity vs the official dense reference
    g = copy.deepcopy(official["g_ema"]).double()
    z = torch.randn(3, 512, dtype=torch.float64, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        ref, wp = g([z])
        ours, _ = mf.forward_gathered(tensors, meta, wp)
        w = mf.mapping(tensors, meta, z)
    err = (ours - ref).abs().max().item()
    print(f"\n{which}: imported-vs-official dense forward max abs err {err:.2e} "
          f"(|output| max {ref.abs().max().item():.1f}), w err {(w - wp[:, 0]).abs().max().item():.1e}")
    assert err <= 1e-5


def _write_variant(official, tmp_path, mutate):
    ck = dict(official["ckpt"])
    ck["g_ema"] = dict(ck["g_ema"])
    ck["args"] = copy.copy(ck["args"])
    mutate(ck)
    p = str(tmp_path / "variant.pt")
    torch.save(ck, p)
    return p


def _expect_error(official, tmp_path, capsys, ckpt, message, data=None, extra=()):
    out = str(tmp_path / "out.safetensors")
    rc = IO.main(["--ckpt", ckpt, "--data", data or official["data"], "--out", out, *extra])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert message in err, err
    assert not os.path.exists(out)
    assert [f for f in os.listdir(tmp_path) if f.startswith(".tmp-")] == []
    return err


def test_reject_missing_key(official, tmp_path, capsys):
    p = _write_variant(official, tmp_path, lambda ck: ck["g_ema"].pop("convs.4.conv.weight"))
    err = _expect_error(official, tmp_path, capsys, p,
                        "'convs.4.conv.weight' missing (expected shape (1, 8, 8, 10, 10, 3))")
    assert p in err


def test_reject_wrong_shape(official, tmp_path, capsys):
    def mut(ck):
        ck["g_ema"]["to_xyzs.1.conv.modulation.weight"] = torch.zeros(8, 256)
    p = _write_variant(official, tmp_path, mut)
    _expect_error(official, tmp_path, capsys, p,
                  "'to_xyzs.1.conv.modulation.weight' expected shape (8, 512), found (8, 256)")


def test_reject_unexpected_key_and_missing_g_ema(official, tmp_path, capsys):
    def mut(ck):
        ck["g_ema"]["noises.noise_0"] = torch.zeros(1)
    p = _write_variant(official, tmp_path, mut)
    _expect_error(official, tmp_path, capsys, p, "'noises.noise_0' unexpected")
    p = _write_variant(official, tmp_path, lambda ck: ck.pop("g_ema"))
    _expect_error(official, tmp_path, capsys, p, "key 'g_ema' is missing")


@pytest.mark.parametrize("field,value,message", [
    ("joints_pool", True, "args.joints_pool: expected False"),
    ("n_inplace_conv", 1, "args.n_inplace_conv: expected 2, found 1"),
    ("entity", "Joint", "args.entity: expected 'Edge', found 'Joint'"),
    ("glob_pos", False, "args.glob_pos: expected True, found False"),
    ("rotation_repr", "repr6d", "args.rotation_repr: expected 'quaternion', found 'repr6d'"),
])
def test_reject_unsupported_args(official, tmp_path, capsys, field, value, message):
    p = _write_variant(official, tmp_path, lambda ck: setattr(ck["args"], field, value))
    err = _expect_error(official, tmp_path, capsys, p, message)
    assert "unsupported training configuration" in err


def test_reject_mask_and_topology_mismatch(official, tmp_path, capsys):
    def mut(ck):
        m = ck["g_ema"]["convs.7.conv.mask"].clone()
        m[..., 0, 5, :] = 1
        ck["g_ema"]["convs.7.conv.mask"] = m
    p = _write_variant(official, tmp_path, mut)
    _expect_error(official, tmp_path, capsys, p, "convs.7.conv.mask does not match the pooling hierarchy")
    bandai = str(tmp_path / "bandai.npy")
    oc.write_edge_rot_data(bandai, names=H.BANDAI_NAMES, parents=H.BANDAI_PARENTS, offsets_cm=np.ones((19, 3)),
                           n_clips=1)
    err = _expect_error(official, tmp_path, capsys, official["zip"], "foot joints ['LeftFoot', 'RightFoot'] not found",
                        data=bandai)
    err = _expect_error(official, tmp_path, capsys, official["zip"],
                        "'convs.9.conv.weight' expected shape (1, 4, 8, 12, 22, 3), found (1, 4, 8, 12, 23, 3)",
                        data=bandai, extra=["--feet", "Foot_L,Foot_R"])
    assert "19 joints" in err


def test_reject_bad_files(official, tmp_path, capsys):
    _expect_error(official, tmp_path, capsys, str(tmp_path / "nope.pt"), "checkpoint file not found")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    _expect_error(official, tmp_path, capsys, str(junk), "cannot read as a PyTorch checkpoint")
    p = _write_variant(official, tmp_path, lambda ck: ck.__setitem__("mean_joints", np.zeros((1, 4, 23, 1))))
    _expect_error(official, tmp_path, capsys, p, "'mean_joints' expected shape (1, 23, 4, 1), found (1, 4, 23, 1)")


def test_missing_torch_message(official, tmp_path):
    fake = tmp_path / "fake"
    (fake / "torch").mkdir(parents=True)
    (fake / "torch" / "__init__.py").write_text("raise ImportError('no torch here')\n")
    out = str(tmp_path / "o.safetensors")
    r = _run_standalone(tmp_path, "--ckpt", official["zip"], "--data", official["data"], "--out", out,
                        env_extra={"PYTHONPATH": str(fake)})
    assert r.returncode == 2
    assert "pip install torch numpy" in r.stderr.splitlines()
    assert not os.path.exists(out)


def test_importer_hierarchy_copy_matches_package():
    for parents, feet in ((H.JASPER_PARENTS, H.JASPER_FEET), (H.BANDAI_PARENTS, H.BANDAI_FEET),
                          ([-1, 0, 1, 2, 3, 4], [5]), ([-1, 0, 0, 0], [])):
        assert IO.build_levels(parents, feet) == H.levels_to_json(H.build_hierarchy(parents, feet))


def test_importer_is_self_contained():
    src = open(SCRIPT).read()
    assert "modi_py" not in src.replace("modi_py/hierarchy.py", "")
    assert "safetensors" not in [line.split()[1] for line in src.splitlines() if line.startswith("import ")]


class _RunsCode:
    """Pickles as a call of `fn(*args)`: what a malicious checkpoint does to run code while it is loaded."""

    def __init__(self, fn, *args):
        self.fn, self.args = fn, args

    def __reduce__(self):
        return self.fn, self.args


@pytest.mark.parametrize("legacy", [False, True], ids=["zip", "legacy"])
def test_checkpoint_that_runs_code_is_refused(official, tmp_path, legacy):
    """A checkpoint whose pickle calls os.system (or builtins.exec) is refused by name; the call never happens."""
    marker = tmp_path / "pwned"
    for fn, arg, shown in ((os.system, f"touch {marker}", f"'{os.system.__module__}.system'"),
                           (exec, f"open({str(marker)!r}, 'w').close()", "'__builtin__.exec'")):  # protocol 2 name
        ck = dict(official["ckpt"])
        ck["args"] = _RunsCode(fn, arg)
        p = str(tmp_path / f"evil_{legacy}.pt")
        torch.save(ck, p, _use_new_zipfile_serialization=not legacy)
        out = str(tmp_path / "evil.safetensors")
        r = _run_standalone(tmp_path, "--ckpt", p, "--data", official["data"], "--out", out)
        assert r.returncode == 2, r.stderr
        assert f"refusing to load global {shown}" in r.stderr and p in r.stderr, r.stderr
        assert not marker.exists() and not os.path.exists(out)


def test_data_file_that_runs_code_is_refused(official, tmp_path):
    """An edge_rot_data.npy object array whose pickle calls os.system is refused by name; nothing runs."""
    marker = tmp_path / "pwned"
    arr = np.empty(1, dtype=object)
    arr[0] = {"rot_edge_no_root": _RunsCode(os.system, f"touch {marker}")}
    p = str(tmp_path / "evil.npy")
    np.save(p, arr, allow_pickle=True)
    out = str(tmp_path / "evil.safetensors")
    r = _run_standalone(tmp_path, "--ckpt", official["zip"], "--data", p, "--out", out)
    assert r.returncode == 2, r.stderr
    assert f"refusing to load global '{os.system.__module__}.system'" in r.stderr and p in r.stderr, r.stderr
    assert not marker.exists() and not os.path.exists(out)


# ---------------------------------------------------------------------------------------------------------------
# import_official.py --discriminator (the checkpoint's 'd' -> MODEL_FORMAT.md §7)
# ---------------------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def official_d(official, tmp_path_factory):
    """The official checkpoint with 'd' = the state dict of a random `reference.OfficialDiscriminator` (randn
    weights, random biases, real masks/scales/blur kernels), written as 040000.pt (zip) and legacy.pt."""
    d = tmp_path_factory.mktemp("official_d")
    torch.manual_seed(5)
    disc = R.perturb_encoder_(R.OfficialDiscriminator(H.JASPER_PARENTS, H.JASPER_FEET, SMALL, R.OFFICIAL_FRAMES), 6)
    ck = dict(official["ckpt"])
    ck["d"] = disc.state_dict()
    zip_p, legacy_p = str(d / "040000.pt"), str(d / "legacy.pt")
    torch.save(ck, zip_p)
    torch.save(ck, legacy_p, _use_new_zipfile_serialization=False)
    return {"dir": d, "ckpt": ck, "disc": disc, "zip": zip_p, "legacy": legacy_p}


@pytest.mark.parametrize("which", ["zip", "legacy"])
def test_import_with_discriminator_matches_official(official, official_d, tmp_path, which):
    out, out_g = str(tmp_path / "gd.safetensors"), str(tmp_path / "g.safetensors")
    r = _run_standalone(tmp_path, "--ckpt", official_d[which], "--data", official["data"], "--out", out,
                        "--discriminator")
    assert r.returncode == 0, r.stderr
    assert f"discriminator channels {SMALL}, keep convs 2, stddev group 4" in r.stdout
    tensors, meta = mf.read_model(out)
    # (1) a valid version-3 file with a discriminator section and no encoder
    assert mf.check_model(tensors, meta) == []
    assert meta["version"] == 3 == mf.content_version(meta)
    assert meta.get("encoder") is None
    dm = meta["discriminator"]
    assert (dm["channels"], dm["keep_convs"], dm["stddev_group"]) == (SMALL, 2, 4)
    tr = dm["training"]
    assert tr["iterations"] == (40000 if which == "zip" else 0)
    assert os.path.basename(official_d[which]) in tr["notes"] and "train.py" in tr["notes"]
    assert "edge_rot_data.npy" in tr["data"]
    d_names = set(mf.discriminator_tensor_shapes(meta))
    assert {k for k in tensors if k.startswith("discriminator.")} == d_names
    # the generator part equals a generator-only import of the same checkpoint
    assert IO.main(["--ckpt", official_d[which], "--data", official["data"], "--out", out_g]) == 0
    tg, mg = mf.read_model(out_g)
    assert {k: v for k, v in meta.items() if k not in ("version", "discriminator")} == \
        {k: v for k, v in mg.items() if k != "version"}
    assert set(tensors) - set(tg) == d_names
    assert all(np.array_equal(tensors[k], tg[k]) for k in tg)
    # (2) the discriminator tensors and metadata equal the in-package converter's exactly
    t_ref, m_ref = R.official_discriminator_to_modi(official_d["ckpt"]["d"], meta, training=tr)
    assert m_ref == dm
    assert set(t_ref) == d_names
    for k in sorted(d_names):
        assert t_ref[k].dtype == tensors[k].dtype == np.float32 and t_ref[k].shape == tensors[k].shape, k
        assert np.array_equal(t_ref[k], tensors[k]), k
    # (3) our format's forward (float64 on the float32 file) vs the official-layout discriminator in float64;
    # B = 8 = two minibatch-stddev groups of 4
    disc = copy.deepcopy(official_d["disc"]).double()
    x = torch.randn(8, 4, 23, 64, dtype=torch.float64, generator=torch.Generator().manual_seed(9))
    with torch.no_grad():
        ref = disc(x)
        ours = mf.discriminate_gathered(tensors, meta, x)
    assert ours.dtype == torch.float64 and ours.shape == ref.shape == (8, 1)
    err = (ours - ref).abs().max().item()
    scale = max(ref.abs().max().item(), 1.0)
    print(f"\n{which}: imported discriminator (float32 file, float64 forward) vs official-layout float64: max abs "
          f"err {err:.2e}, relative {err / scale:.2e} (|logit| max {ref.abs().max().item():.2f})")
    assert err / scale <= 1e-5


def test_import_without_discriminator_flag_writes_no_d_section(official, official_d, tmp_path):
    out = str(tmp_path / "g.safetensors")
    assert IO.main(["--ckpt", official_d["zip"], "--data", official["data"], "--out", out]) == 0
    tensors, meta = mf.read_model(out)
    assert mf.check_model(tensors, meta) == []
    assert meta["version"] == 1 and "discriminator" not in meta and "encoder" not in meta
    assert not [k for k in tensors if k.startswith("discriminator.")]


def test_import_with_encoder_and_discriminator(official, official_d, tmp_path):
    e_ckpt, _ = oc.make_official_encoder_checkpoint(channels=SMALL, hidden=64, seed=13,
                                                    args_overrides={"ckpt_existing": "040000.pt"})
    enc = str(tmp_path / "E.pt")
    torch.save(e_ckpt, enc)
    out = str(tmp_path / "ged.safetensors")
    assert IO.main(["--ckpt", official_d["zip"], "--data", official["data"], "--out", out, "--encoder", enc,
                    "--discriminator"]) == 0
    tensors, meta = mf.read_model(out)
    assert mf.check_model(tensors, meta) == []
    assert meta["version"] == 3 == mf.content_version(meta)
    assert meta["encoder"]["keep_convs"] == 1 and meta["discriminator"]["keep_convs"] == 2
    names = set(mf.tensor_shapes(meta)) | set(mf.encoder_tensor_shapes(meta)) | \
        set(mf.discriminator_tensor_shapes(meta))
    assert set(tensors) == names


def _d_variant(official_d, tmp_path, mutate, name="d_variant.pt"):
    ck = dict(official_d["ckpt"])
    ck["d"] = {k: v.clone() for k, v in ck["d"].items()}
    mutate(ck)
    p = str(tmp_path / name)
    torch.save(ck, p)
    return p


def test_discriminator_flag_refuses_checkpoint_without_d(official, official_d, tmp_path, capsys):
    p = _d_variant(official_d, tmp_path, lambda ck: ck.pop("d"), "no_d.pt")
    err = _expect_error(official, tmp_path, capsys, p, "key 'd' (the discriminator state dict that "
                        "--discriminator imports) is missing (found keys ['args', 'd_optim', 'g', 'g_ema', "
                        "'g_optim', 'mean_joints', 'std_joints'])", extra=["--discriminator"])
    assert p in err
    # the same file imports without the flag
    out = str(tmp_path / "ok.safetensors")
    assert IO.main(["--ckpt", p, "--data", official["data"], "--out", out]) == 0


def test_discriminator_flag_refuses_bad_discriminators(official, official_d, tmp_path, capsys):
    def set_(key, value):
        return lambda ck: ck["d"].__setitem__(key, value)

    cases = [
        (lambda ck: ck["d"].pop("convs.2.convs.1.0.weight"),
         "'convs.2.convs.1.0.weight' missing (expected shape (8, 8, 12, 12, 3))"),
        (set_("final_linear.0.weight", torch.zeros(16, 16 * 4 * 8)),
         "'final_linear.0.weight' expected shape (16, 256), found (16, 512)"),
        (lambda ck: ck["d"]["convs.1.convs.2.1.mask"].__setitem__((Ellipsis, 0, 5, slice(None)), 1.0),
         "convs.1.convs.2.1.mask does not match the pooling hierarchy"),
        (set_("convs.3.skip.0.kernel", torch.ones(1, 4)), "convs.3.skip.0.kernel: expected [0.125, 0.375"),
        (lambda ck: ck["d"]["final_conv.0.weight"].__setitem__((0, 0, 0, 0, 0), float("inf")),
         "final_conv.0.weight: contains NaN or infinity"),
        (set_("noise.weight", torch.zeros(3)), "'noise.weight' unexpected (not part of the official discriminator)"),
        (set_("latent_predictor.linear1.weight", torch.zeros(3, 3)), "this looks like an encoder state dict"),
        (lambda ck: ck.__setitem__("d", [1, 2]), "'d' must be a state dict, found list"),
    ]
    for i, (mutate, msg) in enumerate(cases):
        p = _d_variant(official_d, tmp_path, mutate, f"bad_d{i}.pt")
        err = _expect_error(official, tmp_path, capsys, p, msg, extra=["--discriminator"])
        assert p in err, err
