"""Evaluate a model file (our format) against the held-out Bandai clips, and draw a contact sheet.

`python3 -m modi_py.evaluate --model assets/default.modi.safetensors --data runs/data [--data-dir DIR]
 [--n 512] [--seed 0] [--psi 1] [--json out.json] [--sheet assets/contact_sheet.png]`

Generation: z for seeds seed..seed+n-1 (project RNG, MODEL_FORMAT.md §5), no mixing, truncation psi (default 1)
toward the same mean latent as `modi --truncation` (mean of the mapped z of 4096 seeds from MEAN_LATENT_SEED), run through
`model_format.forward_gathered` (the reference forward of the file, not the trainer's code).
Decoding (generated and real alike): un-normalise with the file's tables, normalise the quaternions, root position =
cumsum of the velocity entity, edge-FK -> joint positions in METRES (offsets cm / 100), (N, T, J, 3), Y up.

Metrics (all on those positions; "real" = the held-out clips, never seen in training):
- foot skating ratio: over both feet (Foot_L/R joints = ankles) and frames t = 1..T-1, among the foot frames that are
  near the ground (ankle height < clip ground + 0.03 m, where the clip ground is the lowest ankle height of that clip
  over both feet), the fraction whose horizontal speed |dx,dz| * fps exceeds 0.30 m/s. Lower is better.
- mean jerk: mean over clips, joints and frames of |d^3 p / dt^3| (m/s^3, third finite difference * fps^3).
- diversity: mean pairwise L2 distance between clips' root-aligned positions (the first frame's Hips x/z subtracted,
  flattened T*J*3), divided by sqrt(T*J): an RMS distance per joint and frame, in metres.
- k-NN precision / recall (Kynkaenniemi et al. 2019) and coverage (Naeem et al. 2020), k = 3, on features
  [root-aligned positions / rms, joint velocities / rms] (rms over the real set, so both halves weigh the same).
- memorisation (supplement Table 6 idea): each clip's nearest-neighbour feature distance to the TRAINING clips;
  generated vs the held-out clips' own distance to the training clips (a generator that copies training clips has
  much smaller distances than held-out real data).
The "reference" column evaluates a random subset of training clips as if it were generated (an upper bound for the
distribution metrics).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from .atomic import atomic_path, write_json

GROUND_MARGIN_M = 0.03
SKATE_SPEED_MS = 0.30
K_NN = 3


def decode(x: np.ndarray, mean: np.ndarray, std: np.ndarray, offsets_cm: np.ndarray, parents: list[int]) -> np.ndarray:
    """Normalised motions (N, 4, J_all, T) -> joint positions (N, T, J_skel, 3) in metres (edge-FK, unit quats)."""
    from .dataset import denormalise, edge_fk
    raw = denormalise(np.asarray(x, dtype=np.float64), np.asarray(mean), np.asarray(std))
    Js = len(parents)
    q = raw[:, :, :Js].transpose(0, 3, 2, 1)  # (N, T, J, 4)
    root = np.cumsum(raw[:, :3, Js], axis=-1).transpose(0, 2, 1)  # (N, T, 3) cm
    return edge_fk(q, root, np.asarray(offsets_cm), parents) / 100.0


def foot_skating(pos: np.ndarray, feet: list[int], fps: float) -> float:
    """Fraction of near-ground foot frames that slide (see module doc). pos (N, T, J, 3) metres."""
    f = pos[:, :, feet]  # (N, T, F, 3)
    ground = f[..., 1].min(axis=(1, 2), keepdims=True)
    near = (f[:, 1:, :, 1] < ground + GROUND_MARGIN_M)
    speed = np.linalg.norm(f[:, 1:, :, [0, 2]] - f[:, :-1, :, [0, 2]], axis=-1) * fps
    n = near.sum()
    return float((near & (speed > SKATE_SPEED_MS)).sum() / max(n, 1))


def jerk_by_joint(pos: np.ndarray, fps: float) -> np.ndarray:
    """Mean |third difference| * fps^3 per joint (J,) in m/s^3, over clips and frames."""
    j = np.diff(pos, n=3, axis=1) * fps ** 3
    return np.linalg.norm(j, axis=-1).mean(axis=(0, 1))


def mean_jerk(pos: np.ndarray, fps: float) -> float:
    """Mean |third difference| * fps^3 over clips, frames and joints (m/s^3): every joint has the same number of
    frames, so this is the mean of `jerk_by_joint`."""
    return float(jerk_by_joint(pos, fps).mean())


def root_aligned(pos: np.ndarray) -> np.ndarray:
    """Subtract the first frame's root (joint 0) x and z: (N, T, J, 3)."""
    p = pos.copy()
    p[..., 0] -= pos[:, :1, :1, 0]
    p[..., 2] -= pos[:, :1, :1, 2]
    return p


def pairwise(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distances between rows of a (N, D) and b (M, D) -> (N, M), float64."""
    d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None] - 2 * a @ b.T
    return np.sqrt(np.maximum(d2, 0))


def diversity(pos: np.ndarray) -> float:
    """Mean pairwise distance of root-aligned clips, as an RMS per joint and frame (metres):
    mean_{a != b} ||P_a - P_b||_2 / sqrt(T * J) over the flattened (T, J, 3) positions."""
    x = root_aligned(pos).reshape(len(pos), -1)
    d = pairwise(x, x)
    n = len(x)
    return float(d.sum() / (n * (n - 1)) / np.sqrt(pos.shape[1] * pos.shape[2]))


def features(pos: np.ndarray, fps: float, scale: tuple[float, float] | None = None):
    """Per clip [root-aligned positions / s_p, velocities / s_v] flattened; returns (features, (s_p, s_v))."""
    p = root_aligned(pos)
    v = np.diff(pos, axis=1) * fps
    if scale is None:
        scale = (float(np.sqrt((p ** 2).mean())), float(np.sqrt((v ** 2).mean())))
    return np.concatenate([p.reshape(len(p), -1) / scale[0], v.reshape(len(v), -1) / scale[1]], 1), scale


def knn_metrics(real: np.ndarray, fake: np.ndarray, k: int = K_NN) -> dict:
    """Precision, recall (k-NN manifolds) and coverage between feature sets real (N, D) and fake (M, D)."""
    drr, dff, drf = pairwise(real, real), pairwise(fake, fake), pairwise(real, fake)
    r_real = np.sort(drr, 1)[:, k]  # index 0 is the point itself
    r_fake = np.sort(dff, 1)[:, k]
    precision = float((drf <= r_real[:, None]).any(0).mean())
    recall = float((drf <= r_fake[None, :]).any(1).mean())
    coverage = float((drf.min(1) <= r_real).mean())
    return {"precision": precision, "recall": recall, "coverage": coverage}


def nn_to_train(feat: np.ndarray, train_feat: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Nearest-neighbour distance of each row of feat to the training features."""
    out = []
    for i in range(0, len(feat), chunk):
        out.append(pairwise(feat[i:i + chunk], train_feat).min(1))
    return np.concatenate(out)


MEAN_LATENT_SEED = 0x6D65_616E  # "mean": the Rust crate's modi::MEAN_LATENT_SEED
MEAN_LATENT_SAMPLES = 4096  # modi::MEAN_LATENT_SAMPLES


def truncation_mean(tensors: dict, meta: dict) -> "torch.Tensor":
    """The truncation centre w̄ (latent_dim,) of the Rust crate: mean of mapping(z) over the 4096 project-RNG z
    starting at MEAN_LATENT_SEED (float64 sum, like `CpuGenerator::mean_latent`)."""
    import torch
    from . import model_format as mf
    from .rng import z_for_seeds
    z = torch.as_tensor(z_for_seeds(MEAN_LATENT_SEED, MEAN_LATENT_SAMPLES, int(meta["latent_dim"])))
    with torch.no_grad():
        w = torch.cat([mf.mapping(tensors, meta, z[i:i + 512]) for i in range(0, len(z), 512)])
    return w.double().mean(0).float()


def generate(tensors: dict, meta: dict, n: int, seed: int, batch: int = 64, psi: float = 1.0) -> np.ndarray:
    """n motions (n, 4, J, T) float32, normalised, for seeds seed..seed+n-1, truncation psi (1 = none)."""
    import torch
    from . import model_format as mf
    from .rng import z_for_seeds
    z = z_for_seeds(seed, n, int(meta["latent_dim"]))
    mean = truncation_mean(tensors, meta) if psi != 1.0 else None
    out = []
    with torch.no_grad():
        for i in range(0, n, batch):
            w = mf.mapping(tensors, meta, torch.as_tensor(z[i:i + batch]))
            wp = mf.make_wplus(w, psi=psi, mean_latent=mean, n_latent=int(meta["n_latent"]))
            x, _ = mf.forward_gathered(tensors, meta, wp)
            out.append(x.numpy())
    return np.concatenate(out)


def contact_sheet(pos: np.ndarray, parents: list[int], path: Path, title: str, n: int = 16) -> None:
    """4x4 stick-figure panels (metres, side view): 8 poses per clip (every 8th frame), horizontal axis = the
    clip's direction of travel (x when nearly in place, then spread as a filmstrip), colour dark -> light = time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = min(n, len(pos))
    fig, axes = plt.subplots(4, 4, figsize=(16, 10))
    for k, ax in enumerate(axes.ravel()):
        ax.axis("off")
        if k >= n:
            continue
        p = pos[k]
        d = p[-1, 0, [0, 2]] - p[0, 0, [0, 2]]
        if np.linalg.norm(d) < 0.2:  # nearly in place: use the facing-independent x axis
            d = np.array([1.0, 0.0])
        d = d / np.linalg.norm(d)
        h = p[..., 0] * d[0] + p[..., 2] * d[1]
        h = h - h[0, 0]
        y = p[..., 1] - p[..., 1].min()
        frames = list(range(0, p.shape[0], 8))
        for i, t in enumerate(frames):
            shift = 0.0 if np.ptp(h[:, 0]) > 0.5 else 0.45 * i  # spread in-place motions as a filmstrip
            c = plt.cm.viridis(0.15 + 0.8 * i / max(len(frames) - 1, 1))
            for j, par in enumerate(parents):
                if par >= 0:
                    ax.plot([h[t, par] + shift, h[t, j] + shift], [y[t, par], y[t, j]], color=c, lw=1.2)
        ax.set_aspect("equal")
        ax.set_title(f"#{k}", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80, format="png")  # PNG whatever path's suffix (an explicit format: no name appended)
        plt.close(fig)


def evaluate(model: Path, data: dict, n: int = 512, seed: int = 0, n_ref: int = 512,
             psi: float = 1.0, gen: np.ndarray | None = None) -> tuple[dict, np.ndarray]:
    """Compute the metric table (generated with truncation psi); returns (results dict, generated positions
    (n, T, J, 3) metres). `gen` (n, 4, J, T), normalised: score these motions instead of the file's (the file
    then only gives the skeleton and tables, e.g. for a trainer checkpoint's G, `padding_ablation`)."""
    from . import model_format as mf
    tensors, meta = mf.read_model(str(model))
    sk = meta["skeleton"]
    parents = sk["parents"]
    scale_off = 1.0 if sk.get("offset_unit", "cm") == "cm" else 100.0  # decode() expects cm
    offsets = np.asarray(sk["offsets"]) * scale_off
    fps = float(sk["fps"])
    feet = [sk["joint_names"].index(f) for f in sk["foot_joints"]]
    mean, std = np.asarray(meta["normalisation"]["mean"]), np.asarray(meta["normalisation"]["std"])
    gen = generate(tensors, meta, n, seed, psi=psi) if gen is None else np.asarray(gen, dtype=np.float32)
    n = len(gen)
    pos_g = decode(gen, mean, std, offsets, parents)
    # real data is decoded with the DATASET tables it was normalised with
    dm, dsd = data["mean"], data["std"]
    pos_h = decode(data["heldout"], dm, dsd, data["offsets"], data["parents"])
    rng = np.random.default_rng(seed)
    tr_idx = rng.choice(len(data["train"]), size=min(n_ref, len(data["train"])), replace=False)
    pos_r = decode(data["train"][tr_idx], dm, dsd, data["offsets"], data["parents"])
    pos_t = decode(data["train"], dm, dsd, data["offsets"], data["parents"])
    f_h, sc = features(pos_h, fps)
    f_g, _ = features(pos_g, fps, sc)
    f_r, _ = features(pos_r, fps, sc)
    f_t, _ = features(pos_t, fps, sc)
    nn_g, nn_h = nn_to_train(f_g, f_t), nn_to_train(f_h, f_t)
    res = {"n_generated": int(n), "n_heldout": int(len(pos_h)), "n_train": int(len(pos_t)), "seed": seed, "psi": psi,
           "thresholds": {"ground_margin_m": GROUND_MARGIN_M, "skate_speed_m_s": SKATE_SPEED_MS, "k": K_NN},
           "generated": {}, "heldout_real": {}, "train_subset_reference": {}}
    for key, pos, f in (("generated", pos_g, f_g), ("heldout_real", pos_h, None),
                        ("train_subset_reference", pos_r, f_r)):
        r = res[key]
        r["foot_skating_ratio"] = foot_skating(pos, feet, fps)
        r["mean_jerk_m_s3"] = mean_jerk(pos, fps)
        r["diversity_m"] = diversity(pos)
        if f is not None:
            r.update(knn_metrics(f_h, f))
    res["generated"]["contact_label_fraction"] = float((gen[:, 0, meta["levels"][-1]["contact_entities"]] > 0.5)
                                                       .mean())
    res["heldout_real"]["contact_label_fraction"] = float(
        (data["heldout"][:, 0, -2:] > 0.5).mean())
    jg, jh = jerk_by_joint(pos_g, fps), jerk_by_joint(pos_h, fps)
    res["jerk_by_joint_m_s3"] = {name: {"generated": float(a), "heldout_real": float(b),
                                        "ratio": float(a / b) if b > 0 else None}
                                 for name, a, b in zip(sk["joint_names"], jg, jh)}
    res["memorisation"] = {
        "generated_nn_to_train_median": float(np.median(nn_g)),
        "heldout_nn_to_train_median": float(np.median(nn_h)),
        "generated_nn_to_train_p5": float(np.percentile(nn_g, 5)),
        "heldout_nn_to_train_p5": float(np.percentile(nn_h, 5)),
        "fraction_generated_closer_than_heldout_p5": float((nn_g < np.percentile(nn_h, 5)).mean()),
    }
    return res, pos_g


def format_table(res: dict) -> str:
    """Markdown table: metric | generated | held-out real | training-subset reference."""
    rows = [("foot skating ratio (lower better)", "foot_skating_ratio", "{:.3f}"),
            ("mean jerk (m/s^3)", "mean_jerk_m_s3", "{:.1f}"),
            ("diversity (m)", "diversity_m", "{:.2f}"),
            ("precision (k=3)", "precision", "{:.3f}"), ("recall (k=3)", "recall", "{:.3f}"),
            ("coverage (k=3)", "coverage", "{:.3f}"), ("contact label fraction", "contact_label_fraction", "{:.3f}")]
    out = ["| metric | generated | held-out real | training subset (reference) |", "|---|---|---|---|"]
    for title, k, fmt in rows:
        cells = []
        for col in ("generated", "heldout_real", "train_subset_reference"):
            v = res[col].get(k)
            cells.append(fmt.format(v) if v is not None else "—")
        out.append(f"| {title} | " + " | ".join(cells) + " |")
    m = res["memorisation"]
    out.append(f"| NN distance to training clips, median (features) | {m['generated_nn_to_train_median']:.2f} | "
               f"{m['heldout_nn_to_train_median']:.2f} | — |")
    out.append(f"| NN distance to training clips, 5th percentile | {m['generated_nn_to_train_p5']:.2f} | "
               f"{m['heldout_nn_to_train_p5']:.2f} | — |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Evaluate a modi model file against the held-out Bandai clips.")
    ap.add_argument("--model", required=True)
    ap.add_argument("--data", default="runs/data", help="dataset cache from modi_py.dataset (built if missing)")
    ap.add_argument("--data-dir", default=None, help="data dir to build the cache from (default $MODI_DATA_DIR)")
    ap.add_argument("--n", type=int, default=512, help="generated motions (>= 500 for the model card)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--psi", type=float, default=1.0, help="truncation toward the mean latent (1 = none), as "
                                                         "modi --truncation")
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--sheet", default=None, help="16-sample contact sheet PNG")
    a = ap.parse_args(argv)
    from . import dataset as ds
    try:
        data = ds.load(Path(a.data))
    except FileNotFoundError:
        data = ds.load(ds.build(ds.resolve_data_dir(a.data_dir), Path(a.data)))
    if len(data["heldout"]) == 0:
        raise SystemExit(f"{a.data}: the dataset cache has no held-out clips")
    if not 0.0 <= a.psi <= 2.0:
        raise SystemExit(f"--psi {a.psi}: expected a truncation in [0, 2]")
    res, pos_g = evaluate(Path(a.model), data, a.n, a.seed, psi=a.psi)
    print(format_table(res))
    print(json.dumps(res["memorisation"]))
    if a.json:
        write_json(a.json, res, indent=1)
    if a.sheet:
        contact_sheet(pos_g, data["parents"], Path(a.sheet),
                      f"{Path(a.model).name}: 16 samples (seeds {a.seed}..{a.seed + 15}, psi {a.psi:g})")


if __name__ == "__main__":
    main()
