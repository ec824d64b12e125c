"""Tests of modi_py/atomic.py (the package's one tmp-file + os.replace implementation) and of its use by the
writers that load a file by name (numpy, matplotlib)."""

import glob
import json
import os
import stat

import numpy as np
import pytest

from modi_py import atomic
from modi_py.atomic import TMP_MARKER, atomic_open, atomic_path, write_bytes, write_json, write_text

PKG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "modi_py")


class Boom(Exception):
    pass


def names(d):
    return sorted(os.listdir(d))


# ---------------------------------------------------------------------------------------------------------------
# atomic_path
# ---------------------------------------------------------------------------------------------------------------

def test_file_appears_with_the_written_bytes(tmp_path):
    target = tmp_path / "out.bin"
    data = bytes(range(256)) * 3
    with atomic_path(target) as tmp:
        assert isinstance(tmp, str)
        assert os.path.dirname(tmp) == str(tmp_path)  # same folder: the rename stays on one filesystem
        assert os.path.exists(tmp) and not target.exists()  # nothing at the target until the block ends
        with open(tmp, "wb") as f:
            f.write(data)
    assert target.read_bytes() == data
    assert names(tmp_path) == ["out.bin"]


def test_replaces_an_existing_file(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old\n")
    with atomic_path(str(target)) as tmp:
        with open(tmp, "w") as f:
            f.write("new\n")
        assert target.read_text() == "old\n"  # readers see the old file while the new one is written
    assert target.read_text() == "new\n"
    assert names(tmp_path) == ["out.txt"]


@pytest.mark.parametrize("exc", [Boom, KeyboardInterrupt])
def test_exception_leaves_the_existing_target_and_no_temporary(tmp_path, exc):
    target = tmp_path / "keep.json"
    target.write_bytes(b'{"old": 1}\n')
    seen = []
    with pytest.raises(exc):
        with atomic_path(target) as tmp:
            seen.append(tmp)
            with open(tmp, "wb") as f:
                f.write(b"half-writ")
            raise exc()
    assert target.read_bytes() == b'{"old": 1}\n'
    assert not os.path.exists(seen[0])
    assert names(tmp_path) == ["keep.json"]


def test_exception_creates_no_target(tmp_path):
    with pytest.raises(Boom):
        with atomic_path(tmp_path / "new.npy") as tmp:
            np.save(tmp, np.zeros(3))
            raise Boom()
    assert names(tmp_path) == []


def test_a_block_that_removes_its_temporary_raises_and_leaves_the_target(tmp_path):
    target = tmp_path / "t.txt"
    target.write_text("old")
    with pytest.raises(FileNotFoundError):
        with atomic_path(target) as tmp:
            os.unlink(tmp)
    assert target.read_text() == "old" and names(tmp_path) == ["t.txt"]


def test_two_writers_to_one_target_use_different_temporaries(tmp_path):
    target = tmp_path / "shared.pt"
    with atomic_path(target) as a, atomic_path(target) as b:
        assert a != b
        assert sorted(os.path.basename(p) for p in (a, b)) == [n for n in names(tmp_path)]
        with open(a, "w") as f:
            f.write("A")
        with open(b, "w") as f:
            f.write("B")
    # b's block ends first (inner context), then a's: the last rename wins, both temporaries are gone
    assert target.read_text() == "A"
    assert names(tmp_path) == ["shared.pt"]


def test_many_temporaries_are_unique(tmp_path):
    target = tmp_path / "x.npz"
    cms = [atomic_path(target) for _ in range(20)]
    tmps = [cm.__enter__() for cm in cms]
    assert len(set(tmps)) == 20
    for cm in reversed(cms):
        cm.__exit__(None, None, None)
    assert names(tmp_path) == ["x.npz"]


@pytest.mark.parametrize("name, suffix", [("m.safetensors", ".safetensors"), ("clips.npz", ".npz"),
                                          ("a.b.npy", ".npy"), ("sheet.png", ".png"), ("checkpoint", ""),
                                          (".hidden", "")])
def test_temporary_name_keeps_the_suffix_and_is_hidden(tmp_path, name, suffix):
    with atomic_path(tmp_path / name) as tmp:
        base = os.path.basename(tmp)
        assert base.startswith(f".{name}{TMP_MARKER}"), base
        if suffix:  # what numpy / matplotlib look at (a target without a suffix gives them none to keep)
            assert os.path.splitext(base)[1] == suffix, base


def test_numpy_writes_exactly_the_temporary_name(tmp_path):
    """np.save / np.savez append .npy / .npz to a name without it: the kept suffix means they write the
    temporary itself, so the renamed file has the data and nothing else is left."""
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    with atomic_path(tmp_path / "a.npy") as tmp:
        np.save(tmp, a)
    with atomic_path(tmp_path / "b.npz") as tmp:
        np.savez(tmp, a=a, b=a * 2)
    assert names(tmp_path) == ["a.npy", "b.npz"]
    np.testing.assert_array_equal(np.load(tmp_path / "a.npy"), a)
    with np.load(tmp_path / "b.npz") as z:
        np.testing.assert_array_equal(z["b"], a * 2)


def test_long_names_fit(tmp_path):
    name = "n" * 200 + ".npy"
    with atomic_path(tmp_path / name) as tmp:
        assert len(os.path.basename(tmp).encode()) <= 255 and tmp.endswith(".npy")
        np.save(tmp, np.ones(2))
    assert names(tmp_path) == [name]


def test_relative_path_and_chdir_inside_the_block(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sub").mkdir()
    with atomic_path("rel.txt") as tmp:
        with open(tmp, "w") as f:
            f.write("x")
        os.chdir(tmp_path / "sub")  # the target was resolved when the block started
    assert (tmp_path / "rel.txt").read_text() == "x"
    assert names(tmp_path / "sub") == []


def test_missing_folder_raises(tmp_path):
    with pytest.raises(FileNotFoundError):
        with atomic_path(tmp_path / "no" / "such" / "f.txt"):
            pass
    assert names(tmp_path) == []


@pytest.mark.skipif(os.name != "posix", reason="POSIX permission bits")
def test_result_has_the_permissions_of_a_plain_open(tmp_path):
    old = os.umask(0o027)
    try:
        with open(tmp_path / "plain", "w"):
            pass
        write_bytes(tmp_path / "atomic", b"x")
        mode = stat.S_IMODE(os.stat(tmp_path / "atomic").st_mode)
        assert mode == stat.S_IMODE(os.stat(tmp_path / "plain").st_mode) == 0o640  # not mkstemp's 0600
        assert atomic._new_file_mode() == 0o640
    finally:
        os.umask(old)


@pytest.mark.skipif(os.name != "posix", reason="POSIX permission bits")
def test_a_writer_that_recreates_the_file_still_gets_the_plain_mode(tmp_path):
    """safetensors' save_file replaces the temporary file by name (a fresh 0600 file): the model files written
    through `model_format.write_model` must still come out 0o666 & ~umask."""
    from safetensors.numpy import save_file
    import numpy as np
    old = os.umask(0o022)
    try:
        with atomic_path(tmp_path / "m.safetensors") as tmp:
            save_file({"a": np.zeros(3, np.float32)}, tmp)
        assert stat.S_IMODE(os.stat(tmp_path / "m.safetensors").st_mode) == 0o644
    finally:
        os.umask(old)


def test_fsync_off_writes_the_same(tmp_path):
    with atomic_path(tmp_path / "f.bin", fsync=False) as tmp:
        with open(tmp, "wb") as f:
            f.write(b"abc")
    assert (tmp_path / "f.bin").read_bytes() == b"abc"


# ---------------------------------------------------------------------------------------------------------------
# atomic_open and the write_* helpers
# ---------------------------------------------------------------------------------------------------------------

def test_atomic_open_text_and_binary(tmp_path):
    with atomic_open(tmp_path / "t.csv", "w", newline="") as f:
        f.write("a,b\r\n1,2\r\n")
    with atomic_open(tmp_path / "b.npy", "wb") as f:
        np.save(f, np.arange(3))  # a file object: np.save appends nothing
    assert (tmp_path / "t.csv").read_bytes() == b"a,b\r\n1,2\r\n"
    np.testing.assert_array_equal(np.load(tmp_path / "b.npy"), np.arange(3))
    assert names(tmp_path) == ["b.npy", "t.csv"]


def test_atomic_open_exception_cleans_up(tmp_path):
    (tmp_path / "t.txt").write_text("old")
    with pytest.raises(Boom):
        with atomic_open(tmp_path / "t.txt") as f:
            f.write("new")
            raise Boom()
    assert (tmp_path / "t.txt").read_text() == "old" and names(tmp_path) == ["t.txt"]


@pytest.mark.parametrize("mode", ["a", "r", "r+", "x", "w+", "ab"])
def test_atomic_open_refuses_other_modes(tmp_path, mode):
    with pytest.raises(ValueError, match="mode"):
        with atomic_open(tmp_path / "t.txt", mode):
            pass
    assert names(tmp_path) == []


def test_write_bytes_and_text(tmp_path):
    write_bytes(tmp_path / "b", b"\x00\xff")
    write_text(tmp_path / "t", "h\u00e9llo\n")
    assert (tmp_path / "b").read_bytes() == b"\x00\xff"
    assert (tmp_path / "t").read_bytes() == "h\u00e9llo\n".encode("utf-8").replace(b"\n", os.linesep.encode())
    write_text(tmp_path / "t", "second")
    assert (tmp_path / "t").read_text(encoding="utf-8") == "second"
    assert names(tmp_path) == ["b", "t"]


def test_write_json_matches_json_dump_plus_newline(tmp_path):
    obj = {"b": [1, 2.5, None], "a": {"x": "y"}, "nan": float("nan")}
    write_json(tmp_path / "o.json", obj, indent=1)
    assert (tmp_path / "o.json").read_text() == json.dumps(obj, indent=1) + "\n"
    write_json(tmp_path / "p.json", obj, trailing_newline=False, sort_keys=True)
    assert (tmp_path / "p.json").read_text() == json.dumps(obj, sort_keys=True)
    assert json.loads((tmp_path / "p.json").read_text().replace("NaN", "null"))["a"] == {"x": "y"}


def test_write_json_unserialisable_touches_nothing(tmp_path):
    (tmp_path / "o.json").write_text("{}\n")
    with pytest.raises(TypeError):
        write_json(tmp_path / "o.json", {"s": {1, 2}})
    with pytest.raises(ValueError):
        write_json(tmp_path / "o.json", {"x": float("inf")}, allow_nan=False)
    assert (tmp_path / "o.json").read_text() == "{}\n" and names(tmp_path) == ["o.json"]


# ---------------------------------------------------------------------------------------------------------------
# the package uses it
# ---------------------------------------------------------------------------------------------------------------

def test_only_atomic_py_renames_into_place():
    """One implementation: no module of the package but atomic.py calls os.replace / os.rename, except the
    standalone importer, which the Rust CLI embeds and runs without the package (so it keeps its own copy)."""
    hits = []
    for p in sorted(glob.glob(os.path.join(PKG, "*.py"))):
        src = open(p, encoding="utf-8").read()
        if any(s in src for s in ("os.replace(", "os.rename(")):
            hits.append(os.path.basename(p))
    assert hits == ["atomic.py", "import_official.py"], hits


def test_contact_sheet_is_png_whatever_the_suffix(tmp_path):
    pytest.importorskip("matplotlib")
    from modi_py.evaluate import contact_sheet
    pos = np.random.RandomState(0).randn(2, 16, 3, 3) * 0.1
    for name in ("sheet.png", "sheet"):
        contact_sheet(pos, [-1, 0, 1], tmp_path / name, "t", n=2)
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert names(tmp_path) == ["sheet", "sheet.png"]


def test_train_csv_log_is_written_atomically(tmp_path):
    pytest.importorskip("torch")
    from modi_py.train import write_csv_atomic
    rows = [{"step": 0, "d": 1.5, "extra": 9}, {"step": 1, "d": 0.25}]
    write_csv_atomic(rows, ["step", "d"], tmp_path / "log" / "train_log.csv")
    assert (tmp_path / "log" / "train_log.csv").read_bytes() == b"step,d\r\n0,1.5\r\n1,0.25\r\n"
    assert names(tmp_path / "log") == ["train_log.csv"]


def test_official_npy_writer_keeps_np_save_bytes(tmp_path):
    pytest.importorskip("torch")
    from modi_py.official_ckpt import _save_npy
    a = np.arange(10, dtype=np.float64).reshape(2, 5)
    np.save(tmp_path / "ref.npy", a.astype(np.float32))
    _save_npy(str(tmp_path / "x.npy"), a)
    _save_npy(str(tmp_path / "no_suffix"), a)  # np.save on a file object: no .npy appended
    assert (tmp_path / "x.npy").read_bytes() == (tmp_path / "ref.npy").read_bytes()
    assert (tmp_path / "no_suffix").read_bytes() == (tmp_path / "ref.npy").read_bytes()
    assert names(tmp_path) == ["no_suffix", "ref.npy", "x.npy"]
