"""Minimal, strict BVH reader and forward kinematics (numpy only).

`read_bvh(path)` parses the HIERARCHY (joint names, parents, OFFSETs, per-joint CHANNELS in the order the file writes
them) and the MOTION block (frames x values). Rotations are converted to rotation matrices / unit quaternions
(w, x, y, z) honouring each joint's own channel order (BVH convention: the channel list is read left to right as
intrinsic rotations, R = R_c1 @ R_c2 @ R_c3). Units are whatever the file uses (Bandai: centimetres, Y up).

`world_transforms(bvh)` runs the file's own FK: every joint's local translation is its position channels when it has
them, else its OFFSET; world R_j = R_parent @ R_local_j, world p_j = p_parent + R_parent @ t_j.

Errors are `BvhError` and always name the file.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


class BvhError(ValueError):
    """A BVH file could not be parsed or used; the message names the file and the problem."""


@dataclass
class Bvh:
    """A parsed BVH file.

    names: joint names (End Sites excluded), parents before children.
    parents: parent index per joint, -1 for the root.
    offsets: (J, 3) float64 OFFSETs in file units.
    channels: per joint, the list of channel names as written (e.g. ["Xposition", ..., "Zrotation", ...]).
    frame_time: seconds per frame.
    motion: (T, sum(len(channels))) float64 raw channel values (degrees for rotations).
    """

    path: str
    names: list[str]
    parents: list[int]
    offsets: np.ndarray
    channels: list[list[str]]
    frame_time: float
    motion: np.ndarray
    channel_start: list[int] = field(default_factory=list)

    @property
    def n_frames(self) -> int:
        return int(self.motion.shape[0])

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise BvhError(f"{self.path}: joint '{name}' not found (joints: {', '.join(self.names)})") from None

    def local_rotations(self) -> np.ndarray:
        """(T, J, 3, 3) local rotation matrices from each joint's rotation channels (identity if none)."""
        T, J = self.n_frames, len(self.names)
        out = np.broadcast_to(np.eye(3), (T, J, 3, 3)).copy()
        for j, chans in enumerate(self.channels):
            R = None
            for k, c in enumerate(chans):
                if not c.endswith("rotation"):
                    continue
                axis = c[0].upper()
                Rk = axis_rotation(axis, np.deg2rad(self.motion[:, self.channel_start[j] + k]))
                R = Rk if R is None else R @ Rk
            if R is not None:
                out[:, j] = R
        return out

    def local_translations(self) -> np.ndarray:
        """(T, J, 3) local translations: position channels where present (missing axes from OFFSET), else OFFSET."""
        T, J = self.n_frames, len(self.names)
        out = np.broadcast_to(self.offsets, (T, J, 3)).copy()
        for j, chans in enumerate(self.channels):
            for k, c in enumerate(chans):
                if c.endswith("position"):
                    out[:, j, "XYZ".index(c[0].upper())] = self.motion[:, self.channel_start[j] + k]
        return out


def axis_rotation(axis: str, angle: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices about 'X', 'Y' or 'Z' by `angle` radians (right-handed)."""
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(angle), np.zeros_like(angle)
    if axis == "X":
        m = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == "Y":
        m = [[c, z, s], [z, o, z], [-s, z, c]]
    elif axis == "Z":
        m = [[c, -s, z], [s, c, z], [z, z, o]]
    else:
        raise ValueError(f"unknown rotation axis {axis!r}")
    return np.stack([np.stack(r, -1) for r in m], -2)


def mat_to_quat(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions (w, x, y, z), w >= 0 (numerically robust)."""
    R = np.asarray(R, dtype=np.float64)
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # Four candidate solutions; pick the best-conditioned one per element.
    cand = np.stack([
        np.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], -1),
        np.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], -1),
        np.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], -1),
        np.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], -1),
    ], -2)  # (..., 4, 4)
    diag = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    best = np.argmax(diag, -1)
    q = np.take_along_axis(cand, best[..., None, None], -2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (w, x, y, z), normalised first -> (..., 3, 3) rotation matrices."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def world_transforms(b: Bvh) -> tuple[np.ndarray, np.ndarray]:
    """The file's own FK. Returns world rotations (T, J, 3, 3) and world positions (T, J, 3) in file units."""
    Rl, tl = b.local_rotations(), b.local_translations()
    T, J = Rl.shape[:2]
    Rw = np.empty_like(Rl)
    pw = np.empty((T, J, 3))
    for j, p in enumerate(b.parents):
        if p < 0:
            Rw[:, j], pw[:, j] = Rl[:, j], tl[:, j]
        else:
            Rw[:, j] = Rw[:, p] @ Rl[:, j]
            pw[:, j] = pw[:, p] + np.einsum("tab,tb->ta", Rw[:, p], tl[:, j])
    return Rw, pw


def strip_comments(text: str) -> str:
    """Text without `#` and `//` comments (to the end of each line), e.g. the official layout's `End Site #name: X`;
    any line ending (LF, CRLF, CR) is accepted."""
    out = []
    for line in text.splitlines():
        cut = [k for k in (line.find("#"), line.find("//")) if k >= 0]
        out.append(line[:min(cut)] if cut else line)
    return "\n".join(out)


def read_bvh(path: str | Path) -> Bvh:
    """Parse a BVH file. Raises BvhError naming the file on any structural problem or non-finite value."""
    path = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise BvhError(f"{path}: cannot read: {e}") from e
    tok = strip_comments(text).split()
    i = 0

    def need(cond: bool, what: str) -> None:
        if not cond:
            raise BvhError(f"{path}: malformed BVH: {what}")

    need(len(tok) > 0 and tok[0] == "HIERARCHY", "expected 'HIERARCHY' at the start")
    i = 1
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[list[str]] = []
    stack: list[int] = []  # joint index per open brace; -2 for End Site
    pending: tuple[str, int] | None = None
    try:
        while i < len(tok) and tok[i] != "MOTION":
            t = tok[i]
            if t in ("ROOT", "JOINT"):
                need(i + 1 < len(tok), f"{t} without a name")
                par = next((s for s in reversed(stack) if s >= 0), -1)
                need(t == "ROOT" or par >= 0, "JOINT outside of ROOT")
                pending = ("joint", par)
                names.append(tok[i + 1])
                parents.append(par)
                offsets.append([0.0, 0.0, 0.0])
                channels.append([])
                i += 2
            elif t == "End":
                need(i + 1 < len(tok) and tok[i + 1] == "Site", "'End' not followed by 'Site'")
                pending = ("end", -2)
                i += 2
            elif t == "{":
                need(pending is not None, "unexpected '{'")
                stack.append(len(names) - 1 if pending[0] == "joint" else -2)
                pending = None
                i += 1
            elif t == "}":
                need(len(stack) > 0, "unbalanced '}'")
                stack.pop()
                i += 1
            elif t == "OFFSET":
                vals = [float(v) for v in tok[i + 1:i + 4]]
                need(len(vals) == 3, "OFFSET needs 3 numbers")
                if stack and stack[-1] >= 0:
                    offsets[stack[-1]] = vals
                i += 4
            elif t == "CHANNELS":
                n = int(tok[i + 1])
                ch = tok[i + 2:i + 2 + n]
                need(len(ch) == n and stack and stack[-1] >= 0, "CHANNELS outside a joint or truncated")
                for c in ch:
                    need(c[0].upper() in "XYZ" and c[1:] in ("position", "rotation"), f"unknown channel '{c}'")
                channels[stack[-1]] = ch
                i += 2 + n
            else:
                raise BvhError(f"{path}: malformed BVH: unexpected token '{t}' in HIERARCHY")
        need(i < len(tok), "no MOTION section")
        need(not stack, "unbalanced braces in HIERARCHY")
        need(tok[i + 1] == "Frames:", "expected 'Frames:'")
        n_frames = int(tok[i + 2])
        need(tok[i + 3] == "Frame" and tok[i + 4] == "Time:", "expected 'Frame Time:'")
        frame_time = float(tok[i + 5])
        vals = np.array(tok[i + 6:], dtype=np.float64)
    except (ValueError, IndexError) as e:
        if isinstance(e, BvhError):
            raise
        raise BvhError(f"{path}: malformed BVH: {e}") from e
    need(len(names) > 0, "no joints")
    n_ch = sum(len(c) for c in channels)
    if vals.size != n_frames * n_ch:
        raise BvhError(f"{path}: MOTION has {vals.size} values, expected Frames {n_frames} x {n_ch} channels "
                       f"= {n_frames * n_ch}")
    motion = vals.reshape(n_frames, n_ch)
    if not np.isfinite(motion).all():
        bad = np.argwhere(~np.isfinite(motion))[0]
        raise BvhError(f"{path}: non-finite value at frame {bad[0]}, channel {bad[1]}")
    if not (frame_time > 0 and np.isfinite(frame_time)):
        raise BvhError(f"{path}: Frame Time must be > 0, found {frame_time}")
    starts = list(np.cumsum([0] + [len(c) for c in channels])[:-1].astype(int))
    return Bvh(path, names, parents, np.array(offsets, dtype=np.float64), channels, frame_time, motion, starts)
