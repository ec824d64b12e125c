"""Discriminator-based checks of a model file with a discriminator section (MODEL_FORMAT.md §7).

    python3 -m modi_py.d_check --model M.safetensors --data runs/data [--n 512] [--json out.json] [--save-npy DIR]

The trained D is a learned realism score: higher = more like the training data. This scores, with the file's own
discriminator (`model_format.discriminate_gathered`, the reference forward of the file) in calls of one
minibatch-stddev group (4 motions, as `modi discriminate` does by default):
- held-out real windows (never trained on), a training subset, generated motions at psi 1 and 0.7, and, when the
  file has an encoder, the held-out windows reconstructed through it (G(E(x)));
- per set the mean / std / quartiles of the logits, and the ROC AUC of held-out real against each other set (0.5:
  D cannot tell them apart; 1: it always ranks the real ones higher).
`--save-npy DIR` also writes the generated psi-1 set and its logits as .npy (so `modi discriminate` can be checked
against this reference on the same motions).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def score(tensors: dict, meta: dict, x: np.ndarray, group: int) -> np.ndarray:
    """Logits (N,) of normalised motions x (N, 4, J, T), N a multiple of `group`, in calls of `group` motions."""
    import torch
    from . import model_format as mf
    out = []
    with torch.no_grad():
        for i in range(0, len(x), group):
            out.append(mf.discriminate_gathered(tensors, meta, torch.as_tensor(x[i:i + group])).reshape(-1).numpy())
    return np.concatenate(out).astype(np.float64)


def auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """ROC AUC: the probability that a random `pos` logit exceeds a random `neg` one (ties count half)."""
    allv = np.concatenate([pos, neg])
    order = allv.argsort(kind="mergesort")
    ranks = np.empty(len(allv))
    ranks[order] = np.arange(1, len(allv) + 1)
    for v in np.unique(allv):  # average ranks of ties
        m = allv == v
        if m.sum() > 1:
            ranks[m] = ranks[m].mean()
    r = ranks[:len(pos)].sum()
    return float((r - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def reconstruct(tensors: dict, meta: dict, x: np.ndarray, batch: int = 64) -> np.ndarray:
    """G(E(x)) of normalised windows x (N, 4, J, T) through the file's encoder and generator."""
    import torch
    from . import model_format as mf
    out = []
    with torch.no_grad():
        for i in range(0, len(x), batch):
            wp = mf.encode_gathered(tensors, meta, torch.as_tensor(x[i:i + batch]))
            y, _ = mf.forward_gathered(tensors, meta, wp)
            out.append(y.numpy())
    return np.concatenate(out)


def d_check(model: Path, data: dict, n: int = 512, seed: int = 0) -> tuple[dict, dict]:
    """(results, sets): logits statistics per set and AUCs against the held-out real windows (module doc)."""
    from . import model_format as mf
    from .evaluate import generate
    tensors, meta = mf.read_model(str(model))
    if meta.get("discriminator") is None:
        raise SystemExit(f"{model}: the file has no discriminator section (export one with "
                         "`python3 -m modi_py.export_model --discriminator`)")
    group = int(meta["discriminator"]["stddev_group"])
    n = n // group * group
    rng = np.random.default_rng(seed)
    held = data["heldout"][:len(data["heldout"]) // group * group][:n].astype(np.float32)
    train = data["train"][rng.choice(len(data["train"]), size=min(n, len(data["train"])), replace=False)].astype(np.float32)
    sets = {"heldout_real": held, "train_real": train,
            "generated_psi1": generate(tensors, meta, n, seed, psi=1.0),
            "generated_psi0.7": generate(tensors, meta, n, seed, psi=0.7)}
    if meta.get("encoder") is not None:
        sets["heldout_reconstructed"] = reconstruct(tensors, meta, held)
    logits = {k: score(tensors, meta, v, group) for k, v in sets.items()}
    res = {"model": str(model), "iterations": meta.get("provenance", {}).get("iterations"),
           "discriminator_iterations": meta["discriminator"].get("training", {}).get("iterations"),
           "stddev_group": group, "scored_in_calls_of": group, "sets": {}}
    for k, v in logits.items():
        res["sets"][k] = {"n": int(len(v)), "mean": float(v.mean()), "std": float(v.std()),
                          "quartiles": [float(q) for q in np.percentile(v, [25, 50, 75])]}
        if k != "heldout_real":
            res["sets"][k]["auc_heldout_real_vs_this"] = auc(logits["heldout_real"], v)
    return res, {**sets, **{f"{k}.logits": v for k, v in logits.items()}}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", required=True, help="model file with a discriminator section")
    ap.add_argument("--data", default="runs/data", help="dataset cache from modi_py.dataset")
    ap.add_argument("--n", type=int, default=512, help="motions per set (rounded down to the stddev group)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--save-npy", default=None, metavar="DIR", help="write generated_psi1.npy and its logits here")
    a = ap.parse_args(argv)
    from . import dataset as ds
    from .atomic import write_json
    res, sets = d_check(Path(a.model), ds.load(Path(a.data)), a.n, a.seed)
    print(json.dumps(res, indent=1))
    if a.json:
        write_json(a.json, res, indent=1)
    if a.save_npy:
        from .atomic import atomic_path
        d = Path(a.save_npy)
        d.mkdir(parents=True, exist_ok=True)
        for k in ("generated_psi1", "generated_psi1.logits"):
            with atomic_path(d / f"{k}.npy") as tmp:
                np.save(tmp, sets[k].astype(np.float32))


if __name__ == "__main__":
    main()
