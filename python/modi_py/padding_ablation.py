"""Issue 9's time-padding ablation: where the clip-edge jerk comes from.

At 73 802 iterations the generated clips' first and last 8 frames carried 3.65x the real jerk and the interior 1.44x
(`jerk_levels`), while real clips show no edge effect; every conv of the official generator pads time with zeros,
so the edge frames see zeros. The ablation trains the same G on from one checkpoint twice for the same number of
iterations, once with the official zero padding and once replicating the edge frames (`train --time-padding
replicate`: keep convs, the up convs' transposed conv + blur and the skips' upsampling), and compares:

    PYTHONPATH=python python3 -m modi_py.padding_ablation --ckpt runs/abl_zeros/checkpoint.pt \
        --ckpt runs/abl_replicate/checkpoint.pt --data runs/data --n 512 --model assets/default.modi.safetensors \
        --json assets/padding_ablation.json

For each checkpoint's G_ema (built with the padding its config records) `n` motions from the project RNG (seeds 0..,
no truncation) are decoded like `evaluate` (dataset tables, edge FK, metres) and their mean position jerk is split
by position in the clip (whole, interior, the first and last EDGE frames), against the held-out real clips; with
`--model` (any model file of the same skeleton) also `evaluate`'s whole table on the same samples.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

EDGE = 8


def jerk_by_position(pos: np.ndarray, fps: float) -> np.ndarray:
    """Mean |third difference| * fps^3 (m/s^3) per frame index (T - 3,) of positions (N, T, J, 3)."""
    return np.linalg.norm(np.diff(pos, n=3, axis=1) * fps ** 3, axis=-1).mean(axis=(0, 2))


def split(jerk: np.ndarray) -> dict:
    """The whole / interior / edge means of a per-frame-index jerk."""
    k = len(jerk)
    return {"whole": float(jerk.mean()), "interior": float(jerk[EDGE:k - EDGE].mean()),
            "edges": float(jerk[np.r_[0:EDGE, k - EDGE:k]].mean())}


def generate_from_checkpoint(ck: dict, n: int, seed: int = 0, batch: int = 64) -> np.ndarray:
    """n normalised motions (n, 4, J, T) from the G_ema of a full trainer checkpoint, with the checkpoint's padding."""
    import torch
    from .hierarchy import build_hierarchy
    from .nets import Generator
    from .rng import z_for_seeds
    cfg, d = ck["config"], ck["data"]
    levels = build_hierarchy(d["parents"], [d["names"].index(f) for f in ("Foot_L", "Foot_R")])
    G = Generator(levels, cfg["channels"], cfg["frames"], cfg["latent"], cfg["n_mlp"],
                  time_padding=cfg.get("time_padding", "zeros"))
    G.load_state_dict(ck["G_ema"])
    G.eval()
    z = torch.as_tensor(z_for_seeds(seed, n, int(cfg["latent"])))
    out = []
    with torch.no_grad():
        for i in range(0, n, batch):
            out.append(G([z[i:i + batch]]).numpy())
    return np.concatenate(out)


def analyse(ckpts: list[Path], data: dict, n: int = 256, seed: int = 0, model: Path | None = None) -> dict:
    """Jerk by position of each checkpoint's samples vs held-out real; with `model` (a file of the same skeleton and
    tables) also `evaluate`'s full metric table on the same samples."""
    from .evaluate import decode, evaluate
    from .train import load_checkpoint
    fps = float(data["fps"]) if "fps" in data else 30.0
    dm, dsd = data["mean"], data["std"]
    real = split(jerk_by_position(decode(np.asarray(data["heldout"], np.float64), dm, dsd, data["offsets"],
                                         data["parents"]), fps))
    rows = []
    for p in ckpts:
        ck = load_checkpoint(p)
        if "G_ema" not in ck:
            raise SystemExit(f"{p}: a compact checkpoint (no G_ema); give the full runs/... checkpoint")
        gen = generate_from_checkpoint(ck, n, seed)
        g = split(jerk_by_position(decode(gen.astype(np.float64), dm, dsd, data["offsets"], data["parents"]), fps))
        row = {"checkpoint": str(p), "step": int(ck["step"]), "time_padding": ck["config"].get("time_padding", "zeros"),
               "jerk_m_s3": g, "ratio_to_real": {k: g[k] / real[k] for k in g}}
        if model is not None:
            res, _ = evaluate(model, data, n, seed, gen=gen)
            row["evaluate"] = {k: res["generated"][k] for k in ("foot_skating_ratio", "mean_jerk_m_s3", "diversity_m",
                                                                  "precision", "recall", "coverage")}
        rows.append(row)
    return {"n_generated": n, "seed": seed, "edge_frames": EDGE, "heldout_real_jerk_m_s3": real, "runs": rows}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ckpt", action="append", required=True, help="full trainer checkpoint (repeat)")
    ap.add_argument("--data", default="runs/data")
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--model", default=None, help="a model file of the same skeleton: also evaluate's full table")
    a = ap.parse_args(argv)
    from . import dataset as ds
    from .atomic import write_json
    res = analyse([Path(c) for c in a.ckpt], ds.load(Path(a.data)), a.n, a.seed, Path(a.model) if a.model else None)
    print(json.dumps(res, indent=1))
    if a.json:
        write_json(a.json, res, indent=1)


if __name__ == "__main__":
    main()
