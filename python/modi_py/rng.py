"""The project latent RNG (docs/MODEL_FORMAT.md §5): SplitMix64 + Box–Muller, identical to `modi-core::rng`.

`normal_z(seed, dim)` gives the z vector (float32, shape (dim,)) of a u64 seed; `z_for_seeds(seed, count, dim)` gives
(count, dim) rows for the seeds seed..seed+count-1 (wrapping u64). The normals are computed in float64 and stored as
float32. Run `python3 -m modi_py.rng --write tests/golden/rng.json` to write the golden.
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np

__all__ = ["SplitMix64", "normal_z", "normal_z_f64", "z_for_seeds", "rng_golden"]

_MASK = (1 << 64) - 1
_TWO_POW_M53 = 2.0 ** -53


class SplitMix64:
    """SplitMix64 stream: `state += 0x9E3779B97F4A7C15`, then the standard mix (wrapping u64)."""

    def __init__(self, seed: int):
        self.state = int(seed) & _MASK

    def next_u64(self) -> int:
        self.state = (self.state + 0x9E3779B97F4A7C15) & _MASK
        z = self.state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
        return z ^ (z >> 31)

    def next_normal(self) -> float:
        """One standard normal (float64) from two outputs a, b (Box–Muller, cosine branch)."""
        a = self.next_u64()
        b = self.next_u64()
        u1 = ((a >> 11) + 1) * _TWO_POW_M53  # in (0, 1]
        u2 = (b >> 11) * _TWO_POW_M53  # in [0, 1)
        return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


def normal_z_f64(seed: int, dim: int = 512) -> np.ndarray:
    """z for `seed` in float64, shape (dim,)."""
    g = SplitMix64(seed)
    return np.array([g.next_normal() for _ in range(dim)], dtype=np.float64)


def normal_z(seed: int, dim: int = 512) -> np.ndarray:
    """z for `seed`, float32, shape (dim,)."""
    return normal_z_f64(seed, dim).astype(np.float32)


def z_for_seeds(seed: int, count: int, dim: int = 512) -> np.ndarray:
    """Rows for seeds seed, seed+1, ..., seed+count-1 (wrapping u64), float32, shape (count, dim)."""
    if count < 0:
        raise ValueError(f"count must be >= 0, found {count}")
    return np.stack([normal_z((int(seed) + k) & _MASK, dim) for k in range(count)]) if count else \
        np.zeros((0, dim), np.float32)


def rng_golden() -> dict:
    """Golden values: the first 8 normals (float32 rounded, printed as float64 JSON numbers) for seeds 0, 1, 42, and
    the first 4 raw SplitMix64 outputs (decimal strings, u64) for the same seeds."""
    out = {"description": "docs/MODEL_FORMAT.md §5: z[k] for k = 0..7 (float32 values) and raw SplitMix64 outputs",
           "seeds": {}}
    for s in (0, 1, 42):
        g = SplitMix64(s)
        raw = [str(g.next_u64()) for _ in range(4)]
        out["seeds"][str(s)] = {"z": [float(v) for v in normal_z(s, 8)], "splitmix64": raw}
    return out


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--write":
        from .atomic import write_json
        write_json(sys.argv[2], rng_golden(), indent=1)
        print("wrote", sys.argv[2])
    else:
        print(json.dumps(rng_golden(), indent=1))
