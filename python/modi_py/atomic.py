"""Atomic file writes: the one implementation of "write a temporary file, then rename it over the target".

A reader of `path` (another process, the Rust side, a crashed run picked up again) sees either the old file or the
complete new one, never a half-written file: the data goes to a temporary file in the target's own folder (same
filesystem, so the rename is atomic), which is flushed to disk and renamed onto `path` with `os.replace` only when
writing succeeded. On any exception (KeyboardInterrupt included) the temporary file is removed and `path` is left
as it was.

    from modi_py.atomic import atomic_path, atomic_open, write_bytes, write_text, write_json

    with atomic_path(out) as tmp:          # a library that wants a file name (numpy, torch, safetensors, matplotlib)
        np.savez(tmp, a=a)
    with atomic_open(out, "w", newline="") as f:   # a library that wants an open file (csv, np.save, pickle)
        csv.writer(f).writerows(rows)
    write_json(out, obj, indent=1)         # json.dumps(obj, indent=1) + "\\n"

Temporary names are `.NAME.tmp-RANDOM.SUFFIX` (`tempfile.mkstemp` in the target folder: unique, so two writers of
one target never share a temporary file; the last rename wins). They keep the target's suffix because some
libraries look at it: `numpy.save`/`savez` append `.npy`/`.npz` to a name without it, matplotlib picks the image
format from it. The hidden `.NAME.tmp-` form matches the Rust side's `.NAME.tmp-PID-N` (modi-core `io.rs`).

The result gets the permissions a plain `open(path, "w")` would give a new file (0o666 & ~umask; mkstemp alone
creates 0600). Standard library only. The standalone importer `import_official.py` (embedded by the Rust CLI and
run without this package) keeps its own copy of the pattern.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from typing import IO, Any, Iterator, Union

__all__ = ["TMP_MARKER", "atomic_path", "atomic_open", "write_bytes", "write_text", "write_json"]

PathLike = Union[str, "os.PathLike[str]"]

#: Part of every temporary name (`.NAME` + TMP_MARKER + random + suffix): find leftovers with `TMP_MARKER in name`.
TMP_MARKER = ".tmp-"

_MAX_PREFIX_BYTES = 96  # keep `.NAME.tmp-RANDOM.SUFFIX` well under the usual 255-byte file-name limit


def _new_file_mode() -> int:
    """0o666 & ~umask: the mode `open(path, "w")` gives a new file."""
    try:  # Linux reports the umask without changing it (os.umask can only set it, which is racy with threads)
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    umask = os.umask(0o022)
    os.umask(umask)
    return 0o666 & ~umask


def _fsync_file(path: str) -> None:
    fd = os.open(path, os.O_RDWR if os.name == "nt" else os.O_RDONLY)  # Windows needs write access to flush
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: str) -> None:
    """Make the rename itself durable (POSIX); best effort: some filesystems refuse to fsync a folder."""
    if os.name == "nt":
        return
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: PathLike, *, fsync: bool = True) -> Iterator[str]:
    """Yield a temporary file name (str) in `path`'s folder; write the new content of `path` to it in the block.

    When the block exits normally the temporary file is fsync'ed (if `fsync`) and renamed onto `path` with
    `os.replace` (atomic; an existing `path` is replaced). When the block raises, the temporary file is removed,
    `path` is untouched and the exception propagates. The temporary file already exists (empty) when the block
    starts, so it can be reopened, truncated or overwritten by name; it keeps `path`'s suffix (see the module
    docstring). The folder of `path` must exist.
    """
    target = os.path.abspath(os.fspath(path))
    folder, name = os.path.split(target)
    suffix = os.path.splitext(name)[1]
    stem = name if len(os.fsencode(name)) <= _MAX_PREFIX_BYTES else name[:24]
    fd, tmp = tempfile.mkstemp(prefix=f".{stem}{TMP_MARKER}", suffix=suffix, dir=folder)
    os.close(fd)
    mode = _new_file_mode()
    try:
        os.chmod(tmp, mode)
        yield tmp
        # again: some writers replace the file by name (safetensors' save_file recreates it 0600)
        os.chmod(tmp, mode)
        if fsync:
            _fsync_file(tmp)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    if fsync:
        _fsync_dir(folder)


@contextlib.contextmanager
def atomic_open(path: PathLike, mode: str = "w", *, fsync: bool = True, **open_kwargs: Any) -> Iterator[IO]:
    """`open(tmp, mode, **open_kwargs)` on an `atomic_path(path)` temporary: yields the open file, which is closed
    and renamed onto `path` when the block exits normally (removed, `path` untouched, when it raises).

    `mode` is "w" / "wt" (text; `open_kwargs` such as encoding= and newline= pass through) or "wb" (binary).
    """
    if mode not in ("w", "wt", "wb"):
        raise ValueError(f"atomic_open: mode must be 'w', 'wt' or 'wb', not {mode!r}")
    with atomic_path(path, fsync=fsync) as tmp:
        with open(tmp, mode, **open_kwargs) as f:
            yield f


def write_bytes(path: PathLike, data: bytes, *, fsync: bool = True) -> None:
    """Write `data` to `path` atomically."""
    with atomic_open(path, "wb", fsync=fsync) as f:
        f.write(data)


def write_text(path: PathLike, text: str, *, encoding: str = "utf-8", newline: str | None = None,
               fsync: bool = True) -> None:
    """Write `text` to `path` atomically (text mode: `newline` as for `open`, None = the platform line ending)."""
    with atomic_open(path, "w", fsync=fsync, encoding=encoding, newline=newline) as f:
        f.write(text)


def write_json(path: PathLike, obj: Any, *, trailing_newline: bool = True, encoding: str = "utf-8",
               fsync: bool = True, **json_kwargs: Any) -> None:
    """Write `json.dumps(obj, **json_kwargs)` (plus "\\n" if `trailing_newline`) to `path` atomically.

    The object is serialised before anything is created, so an unserialisable object raises with no file touched.
    """
    text = json.dumps(obj, **json_kwargs)
    write_text(path, text + "\n" if trailing_newline else text, encoding=encoding, fsync=fsync)
