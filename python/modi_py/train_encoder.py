"""Train the MoDi encoder E (motion -> W+) against a FROZEN generator, and evaluate it on held-out clips.

    python3 -m modi_py.train_encoder --model assets/default.modi.safetensors --data runs/data \
        --data-dir /work/shared/data --out M.safetensors [--hidden H] [--iters N] \
        [--mask none|prefix:K|inbetween:K|mixed] [--batch 16] [--threads N] [--stop-at HH:MM] [--ckpt enc_ckpt.pt]
    python3 -m modi_py.train_encoder --eval --model M.safetensors --data runs/data [--mask prefix:16] [--json J]

Training (the official `train_encoder.py` defaults, spec §4.2 and §4.4):
- E is the official encoder (the D trunk with one keep conv per residual block down to level 1 = official
  latent_rec_idx 4, then EqualLinear(C·J·T -> hidden, lrelu) and EqualLinear(hidden -> n_latent·latent)), in the
  gathered layout of `nets.Encoder`; its channels default to the generator's.
- G is loaded from the model file (`nets.Generator.from_model`: its tensors and its time padding, MODEL_FORMAT.md
  "time_padding") and frozen (no parameter gets a gradient; the gradient flows through it into E).
- x: a batch of TRAINING clips (`modi_py.dataset`, the same cache and split as `modi_py.train`; the held-out clips
  are used only by `--eval`), normalised with the model file's tables. The encoder sees `mask(x)`, the losses compare
  the reconstruction r = G.synthesis(E(mask(x))) with the FULL x:
  - L_rec = 10 · MSE(r, x) in normalised space, all entities and channels;
  - L_pos = 1 · MSE of the edge-FK joint positions of r and x with the root position zeroed (use_local_pos), in
    the model's offset unit (cm for our models);
  - L_contact = 1000 · BCE(sigmoid(12 (r_c − 0.5)), c) on channel 0 of the contact entities (r_c un-normalised;
    c the real 0/1 labels), computed from the logits (the numerically stable form of the same BCE);
  - L_glob = 20 · (MSE on the global-position entity + MSE on the root-rotation entity), normalised space.
- Adam lr 0.002·16/17, betas (0, 0.99^(16/17)), batch 16.
- Masks (the INTENDED behaviour of spec §11, which the official code breaks at HEAD): `none` (inversion),
  `prefix:K` (frames 0..K-1 kept), `inbetween:K` (first and last K kept), `mixed` (per sample: none, prefix with K
  uniform in [T/8, 3T/4], or in-between with K uniform in [T/8, 3T/8], each with probability 1/3). Hidden frames are
  0 (the dataset mean) in all channels of all entities.

Outputs: `--out` = the generator's tensors and metadata unchanged plus the encoder section (metadata version 2, or 4
for a generator with `"time_padding"`; `encoder.training` = iterations, mask, data, losses); `--ckpt` a resumable
checkpoint (E, Adam second moments, step, RNG stream, config, loss history; resumed when it exists unless `--fresh`;
saved every `--ckpt-minutes`, on SIGTERM/SIGINT and at the end); `<log-dir>/encoder_log.csv` the per-step losses.
Every file is written atomically.

Evaluation (`evaluate_encoder`, `--eval`): on the held-out windows, the normalised reconstruction error (MSE per
value and the per-clip squared L2 of supplement eq. 11), the joint position error in mm (global: root integrated
from the velocity entity; local: root position zeroed) as mean and 95th percentile over joints × frames × clips,
per body part (from the joint names), and the foot-contact accuracy (r_c > 0.5 vs c > 0.5).

Shapes: motions (B, 4, J, T) normalised; W+ (B, n_latent, latent); positions (B, J_skel, T, 3).
"""
from __future__ import annotations

import argparse
import copy
import csv
import hashlib
import json
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from . import model_format as mf
from .atomic import atomic_path, write_text
from .hierarchy import Level, build_hierarchy
from .nets import Encoder, Generator, edge_fk_torch

LOSS_WEIGHTS = {"rec": 10.0, "pos": 1.0, "contact": 1000.0, "glob": 20.0}
LOG_KEYS = ["step", "time_s", "loss", "rec", "pos", "contact", "glob"]
CKPT_FORMAT = "modi-encoder-checkpoint"


def default_config() -> dict:
    """Encoder training configuration (JSON-serialisable). channels None = the generator's; hidden None =
    n_latent · latent (official 7168); stop_level None = max(0, L - 4) (official latent_rec_idx 4)."""
    return {"channels": None, "hidden": None, "stop_level": None, "keep_convs": 1, "batch": 16, "lr": 0.002,
            "mask": "none", "seed": 0, "weights": dict(LOSS_WEIGHTS)}


# ---------------------------------------------------------------------------------------------------------------
# model and data
# ---------------------------------------------------------------------------------------------------------------

def model_levels(meta: dict) -> list[Level]:
    """The hierarchy of a model file's skeleton (the loader's recomputation)."""
    sk = meta["skeleton"]
    return build_hierarchy(sk["parents"], [sk["joint_names"].index(n) for n in sk["foot_joints"]])


def load_generator(tensors: dict, meta: dict, device: str = "cpu") -> Generator:
    """The frozen generator of a model file: nets.Generator with the file's tensors and time padding
    (`Generator.from_model`; eval, no gradients)."""
    G = Generator.from_model(tensors, meta, model_levels(meta))
    G = G.to(device).eval()
    for p in G.parameters():
        p.requires_grad_(False)
    return G


def read_model_checked(path: str) -> tuple[dict, dict]:
    """read_model + check_model; raises SystemExit naming the file and every problem."""
    tensors, meta = mf.read_model(path)
    probs = mf.check_model(tensors, meta)
    if probs:
        raise SystemExit(f"{path}: invalid model file: " + "; ".join(probs))
    return tensors, meta


def model_tables(meta: dict) -> tuple[np.ndarray, np.ndarray]:
    """The model's normalisation tables, entity-major (J, 4) float64."""
    return (np.asarray(meta["normalisation"]["mean"], np.float64), np.asarray(meta["normalisation"]["std"],
                                                                               np.float64))


def clips_for_model(data: dict, meta: dict, split: str) -> np.ndarray:
    """The `split` ('train' or 'heldout') clips of a dataset cache, normalised with the MODEL's tables (re-normalised
    when the cache's tables differ), float32 (N, 4, J, T). The skeleton must be the model's."""
    names = list(meta["skeleton"]["joint_names"])
    if list(data["names"]) != names:
        raise SystemExit(f"dataset joints {list(data['names'])} differ from the model's {names}")
    x = np.asarray(data[split])
    T = meta["levels"][-1]["frames"]
    if x.ndim != 4 or x.shape[1:] != (4, meta["levels"][-1]["entities"], T):
        raise SystemExit(f"dataset {split} clips have shape {x.shape}, the model needs (N, 4, "
                         f"{meta['levels'][-1]['entities']}, {T})")
    mean, std = model_tables(meta)
    dm, ds_ = np.asarray(data["mean"], np.float64), np.asarray(data["std"], np.float64)
    if dm.shape == mean.shape and np.allclose(dm, mean, rtol=1e-6, atol=1e-9) and np.allclose(ds_, std, rtol=1e-6):
        return x.astype(np.float32, copy=False)
    raw = x * ds_.T[None, :, :, None] + dm.T[None, :, :, None]
    return ((raw - mean.T[None, :, :, None]) / std.T[None, :, :, None]).astype(np.float32)


# ---------------------------------------------------------------------------------------------------------------
# masks and losses
# ---------------------------------------------------------------------------------------------------------------

def mask_keep(spec: str, B: int, T: int, gen: torch.Generator | None = None) -> torch.Tensor | None:
    """Per-sample frame keep factors (B, T) float32 for a mask spec (None for 'none'). 'mixed' draws, per sample,
    none / prefix K ~ U[T/8, 3T/4] / in-between K ~ U[T/8, 3T/8] with probability 1/3 each (from `gen`)."""
    kind, k = mf.parse_mask(spec)
    if kind == "none":
        return None
    if kind != "mixed":
        return torch.as_tensor(mf.frame_keep(spec, T), dtype=torch.float32).expand(B, T).clone()
    keep = torch.ones(B, T)
    choice = torch.randint(3, (B,), generator=gen)
    lo = max(1, T // 8)
    kp = torch.randint(lo, max(lo, 3 * T // 4) + 1, (B,), generator=gen)
    ki = torch.randint(lo, max(lo, 3 * T // 8) + 1, (B,), generator=gen)
    for b in range(B):
        if choice[b] == 1:
            keep[b] = torch.as_tensor(mf.frame_keep(f"prefix:{int(kp[b])}", T))
        elif choice[b] == 2:
            keep[b] = torch.as_tensor(mf.frame_keep(f"inbetween:{int(ki[b])}", T))
    return keep


class EncoderLosses:
    """The official encoder losses (spec §4.4) for one model's tables and skeleton.

    __call__(rec, x) with rec = G(E(mask(x))) and x the full motion, both (B, 4, J, T) normalised ->
    dict rec, pos, contact, glob (unweighted means) and loss (weighted sum)."""

    def __init__(self, meta: dict, weights: dict | None = None, device: str = "cpu"):
        mean, std = model_tables(meta)
        self.mean = torch.as_tensor(mean, dtype=torch.float32, device=device)
        self.std = torch.as_tensor(std, dtype=torch.float32, device=device)
        sk = meta["skeleton"]
        self.parents = [int(p) for p in sk["parents"]]
        self.offsets = torch.as_tensor(np.asarray(sk["offsets"], np.float64), dtype=torch.float32, device=device)
        lv = meta["levels"][-1]
        self.glob = int(lv["global_position_entity"])
        self.contacts = list(lv["contact_entities"])
        self.weights = dict(LOSS_WEIGHTS, **(weights or {}))

    def raw(self, x: torch.Tensor) -> torch.Tensor:
        """Un-normalised (B, 4, J, T)."""
        return x * self.std.t().to(x.dtype)[None, :, :, None] + self.mean.t().to(x.dtype)[None, :, :, None]

    def local_positions(self, x: torch.Tensor) -> torch.Tensor:
        """Edge-FK joint positions (B, J_skel, T, 3) with the root position zeroed (use_local_pos)."""
        raw = self.raw(x)
        Js = len(self.parents)
        q = raw[:, :, :Js].permute(0, 2, 3, 1)
        root = raw.new_zeros(raw.shape[0], raw.shape[-1], 3)
        return edge_fk_torch(q, root, self.offsets.to(x.dtype), self.parents)

    def __call__(self, rec: torch.Tensor, x: torch.Tensor) -> dict:
        out = {"rec": F.mse_loss(rec, x), "pos": F.mse_loss(self.local_positions(rec), self.local_positions(x))}
        c_rec = self.raw(rec)[:, 0, self.contacts]
        label = self.raw(x)[:, 0, self.contacts].clamp(0, 1)
        out["contact"] = F.binary_cross_entropy_with_logits(12 * (c_rec - 0.5), label)
        out["glob"] = F.mse_loss(rec[:, :, self.glob], x[:, :, self.glob]) + F.mse_loss(rec[:, :, 0], x[:, :, 0])
        out["loss"] = sum(self.weights[k] * out[k] for k in LOSS_WEIGHTS)
        return out


# ---------------------------------------------------------------------------------------------------------------
# trainer
# ---------------------------------------------------------------------------------------------------------------

def file_sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class EncoderTrainer:
    """E, its Adam optimiser, the frozen G and the training clips; `step()` runs one iteration.

    G: the frozen generator (`load_generator`); meta: its model metadata; train_x (N, 4, J, T) float32 normalised
    training clips; cfg: `default_config()` keys."""

    def __init__(self, G: Generator, meta: dict, train_x: np.ndarray, cfg: dict, device: str = "cpu"):
        self.cfg, self.meta, self.device = dict(cfg), meta, torch.device(device)
        L = len(meta["levels"])
        self.cfg["channels"] = list(cfg["channels"] or [lv["channels"] for lv in meta["levels"]])
        self.cfg["stop_level"] = max(0, L - 4) if cfg["stop_level"] is None else int(cfg["stop_level"])
        self.cfg["hidden"] = int(cfg["hidden"] or int(meta["n_latent"]) * int(meta["latent_dim"]))
        mf.parse_mask(self.cfg["mask"])
        torch.manual_seed(self.cfg["seed"])
        self.E = Encoder(model_levels(meta), self.cfg["channels"], [lv["frames"] for lv in meta["levels"]],
                         int(meta["latent_dim"]), int(meta["n_latent"]), self.cfg["stop_level"],
                         int(self.cfg["keep_convs"]), self.cfg["hidden"]).to(self.device)
        self.G = G
        ratio = 16 / 17  # official: the D optimiser's lazy-regularisation ratio
        self.optim = torch.optim.Adam(self.E.parameters(), lr=self.cfg["lr"] * ratio, betas=(0.0, 0.99 ** ratio))
        self.losses = EncoderLosses(meta, self.cfg["weights"], device)
        self.train = torch.as_tensor(train_x)
        if self.train.shape[0] < 1:
            raise ValueError("no training clips")
        self.gen = torch.Generator().manual_seed(self.cfg["seed"] + 1)
        self.step_i, self.wall = 0, 0.0
        self.history: list[dict] = []

    def batch(self) -> tuple[torch.Tensor, torch.Tensor | None]:
        """A random batch of training clips (B, 4, J, T) and its keep factors (B, T) or None."""
        idx = torch.randint(self.train.shape[0], (self.cfg["batch"],), generator=self.gen)
        x = self.train[idx].to(self.device)
        keep = mask_keep(self.cfg["mask"], x.shape[0], x.shape[-1], self.gen)
        return x, (keep.to(self.device) if keep is not None else None)

    def step(self, x: torch.Tensor | None = None, keep: torch.Tensor | None = None) -> dict:
        """One Adam step on the encoder losses; x (B, 4, J, T) and keep (B, T) default to a random batch."""
        if x is None:
            x, keep = self.batch()
        wp = self.E(x, mask=keep)
        rec = self.G.synthesis(wp)
        terms = self.losses(rec, x)
        self.optim.zero_grad(set_to_none=True)
        terms["loss"].backward()
        self.optim.step()
        log = {"step": self.step_i, **{k: float(v.detach()) for k, v in terms.items()}}
        self.step_i += 1
        return log

    def state_dict(self) -> dict:
        opt = copy.deepcopy(self.optim.state_dict())
        for st in opt["state"].values():
            st.pop("exp_avg", None)  # beta1 = 0: overwritten by the next gradient before it is read
        return {"format": CKPT_FORMAT, "version": 1, "config": self.cfg, "E": self.E.state_dict(), "optim": opt,
                "step": self.step_i, "wall_s": self.wall, "rng": self.gen.get_state(),
                "torch_rng": torch.get_rng_state(), "history": self.history}

    def load_state_dict(self, ck: dict) -> None:
        self.E.load_state_dict(ck["E"])
        opt = copy.deepcopy(ck["optim"])
        for st in opt["state"].values():
            st.setdefault("exp_avg", torch.zeros_like(st["exp_avg_sq"]))
        self.optim.load_state_dict(opt)
        self.step_i, self.wall = int(ck["step"]), float(ck.get("wall_s", 0.0))
        self.gen.set_state(ck["rng"])
        torch.set_rng_state(ck["torch_rng"])
        self.history = list(ck.get("history", []))

    def save(self, path: Path, extra: dict | None = None) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            torch.save(dict(self.state_dict(), **(extra or {})), tmp)


def load_encoder_checkpoint(path: Path) -> dict:
    """torch.load of a checkpoint written by `EncoderTrainer.save` (our own file: RNG states need
    weights_only=False)."""
    ck = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(ck, dict) or ck.get("format") != CKPT_FORMAT:
        raise SystemExit(f"{path}: not an encoder training checkpoint (format '{CKPT_FORMAT}')")
    return ck


def write_log(history: list[dict], csv_path: Path) -> None:
    """The per-step losses as CSV (atomically)."""
    from .train import write_csv_atomic
    write_csv_atomic(history, LOG_KEYS, csv_path)


def write_encoder_model(path: str, gen_tensors: dict, gen_meta: dict, E: Encoder, training: dict) -> None:
    """Write the generator's tensors and metadata unchanged plus E as the encoder section (version 2)."""
    enc_t = {k: v.cpu().numpy() for k, v in E.export_tensors().items()}
    tensors, meta = mf.with_encoder(gen_tensors, gen_meta, enc_t, E.meta_section(training))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    mf.write_model(str(path), tensors, meta)


# ---------------------------------------------------------------------------------------------------------------
# evaluation
# ---------------------------------------------------------------------------------------------------------------

BODY_PARTS = ("head", "arms", "legs", "torso")


def body_part(name: str) -> str:
    """Body part of a joint name: head (head, neck), arms (shoulder, arm, hand, ...), legs (leg, foot, toe, ...),
    torso (everything else: hips, spine, chest)."""
    n = name.lower()
    if any(k in n for k in ("head", "neck")):
        return "head"
    if any(k in n for k in ("shoulder", "clavicle", "arm", "hand", "elbow", "wrist", "finger", "thumb")):
        return "arms"
    if any(k in n for k in ("leg", "foot", "toe", "knee", "ankle", "thigh", "calf", "shin")):
        return "legs"
    return "torso"


def _positions(losses: EncoderLosses, x: torch.Tensor, local: bool) -> torch.Tensor:
    """(B, J_skel, T, 3) edge-FK positions in the offset unit; global: root = cumsum of the velocity entity."""
    if local:
        return losses.local_positions(x)
    raw = losses.raw(x)
    Js = len(losses.parents)
    q = raw[:, :, :Js].permute(0, 2, 3, 1)
    root = torch.cumsum(raw[:, :3, Js], dim=-1).transpose(1, 2)
    return edge_fk_torch(q, root, losses.offsets.to(x.dtype), losses.parents)


@torch.no_grad()
def evaluate_encoder(E: Encoder, G: Generator, meta: dict, x: np.ndarray, mask: str | None = None,
                     batch: int = 64) -> dict:
    """Reconstruction metrics of G(E(mask(x))) vs x on clips x (N, 4, J, T) normalised (held-out windows):
    rec_mse (per value, normalised), rec_l2_sq (per clip sum of squares, supplement eq. 11), joint position error in
    mm (global and local: mean, p95, per body part mean), root position error (mm, mean), foot-contact accuracy."""
    losses = EncoderLosses(meta)
    unit_mm = {"cm": 10.0, "m": 1000.0}[meta["skeleton"]["offset_unit"]]
    names = list(meta["skeleton"]["joint_names"])
    parts = np.array([body_part(n) for n in names])
    sq, l2, errs_g, errs_l, root_e, acc = [], [], [], [], [], []
    for i in range(0, len(x), batch):
        xb = torch.as_tensor(x[i:i + batch]).float()
        keep = mask_keep(mask or "none", xb.shape[0], xb.shape[-1])
        rec = G.synthesis(E(xb, mask=keep))
        d = (rec - xb).double()
        sq.append(d.pow(2).sum().item())
        l2.append(d.pow(2).flatten(1).sum(1))
        pg_r, pg_x = _positions(losses, rec, False), _positions(losses, xb, False)
        errs_g.append((pg_r - pg_x).norm(dim=-1).double())  # (B, J, T)
        errs_l.append((_positions(losses, rec, True) - _positions(losses, xb, True)).norm(dim=-1).double())
        root_e.append((pg_r[:, 0] - pg_x[:, 0]).norm(dim=-1).double())
        c_r = losses.raw(rec)[:, 0, losses.contacts] > 0.5
        c_x = losses.raw(xb)[:, 0, losses.contacts] > 0.5
        acc.append((c_r == c_x).double().flatten())
    out = {"clips": int(len(x)), "mask": mask or "none", "rec_mse": float(sum(sq) / x.size),
           "rec_l2_sq": float(torch.cat(l2).mean())}
    for tag, e in (("global", torch.cat(errs_g)), ("local", torch.cat(errs_l))):
        mm = e.numpy() * unit_mm  # (N, J, T)
        out[f"pos_{tag}_mm"] = {"mean": float(mm.mean()), "p95": float(np.percentile(mm, 95)),
                                "by_part": {p: float(mm[:, parts == p].mean()) for p in BODY_PARTS
                                            if (parts == p).any()}}
    out["root_mm_mean"] = float(torch.cat(root_e).mean()) * unit_mm
    out["contact_accuracy"] = float(torch.cat(acc).mean())
    return out


# ---------------------------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------------------------

def _load_data(a) -> dict:
    from . import dataset as ds
    try:
        return ds.load(Path(a.data))
    except FileNotFoundError:
        data_dir = ds.resolve_data_dir(a.data_dir)
        ds.build(data_dir, Path(a.data) if not str(a.data).endswith(".npz") else Path(a.data).parent)
        return ds.load(Path(a.data))


def _run_eval(a) -> None:
    tensors, meta = read_model_checked(a.model)
    if meta.get("encoder") is None:
        raise SystemExit(f"{a.model}: has no encoder section (train one with --out first)")
    if a.clips:
        # normalised windows from elsewhere, e.g. `modi invert`'s <stem>.target.npy of a BVH from another source
        x = np.load(a.clips).astype(np.float32)
        want = (4, meta["levels"][-1]["entities"], meta["levels"][-1]["frames"])
        if x.ndim != 4 or x.shape[1:] != want:
            raise SystemExit(f"--clips {a.clips}: expected normalised windows (N, {want[0]}, {want[1]}, {want[2]}), "
                             f"found {x.shape}")
    else:
        x = clips_for_model(_load_data(a), meta, "heldout")
    G = load_generator(tensors, meta)
    E = Encoder.from_meta(meta, model_levels(meta))
    E.load_export_tensors(tensors)
    E.eval()
    res = evaluate_encoder(E, G, meta, x, a.mask)
    res["model"] = a.model
    res["clips_file"] = a.clips or "held-out split of --data"
    text = json.dumps(res, indent=1)
    print(text)
    if a.json:
        write_text(a.json, text + "\n")


def main(argv: list[str] | None = None) -> None:
    from .train import parse_stop_at
    ap = argparse.ArgumentParser(description="Train (or --eval) the MoDi encoder against a frozen generator.")
    ap.add_argument("--model", required=True, help="model file: the frozen generator (training) or the file whose "
                                                   "encoder is evaluated (--eval)")
    ap.add_argument("--data", default="runs/data", help="dataset cache (folder or .npz) from modi_py.dataset")
    ap.add_argument("--data-dir", default=None, help="build the cache from this folder if missing "
                                                     "(default $MODI_DATA_DIR)")
    ap.add_argument("--out", default=None, help="output model file: the generator + the trained encoder")
    ap.add_argument("--ckpt", default=None, help="resumable checkpoint (default <out>.enc_ckpt.pt)")
    ap.add_argument("--fresh", action="store_true", help="ignore an existing --ckpt")
    ap.add_argument("--init-from", default=None, metavar="MODEL",
                    help="warm start: take E's weights from this model file's encoder (same channels and hidden), "
                         "e.g. to adapt a shipped encoder to a further-trained generator; fresh Adam state")
    ap.add_argument("--hidden", type=int, default=None, help="predictor width (default n_latent*latent, official)")
    ap.add_argument("--channels", default=None, help="encoder channels coarse->fine (default: the generator's)")
    ap.add_argument("--iters", type=int, default=None, help="stop after this many total iterations")
    ap.add_argument("--mask", default=None, help="none | prefix:K | inbetween:K | mixed (default none; with --eval: "
                                                 "the mask the held-out clips are encoded with)")
    ap.add_argument("--batch", type=int, default=None)
    ap.add_argument("--lr", type=float, default=None, help="base learning rate (default 0.002, times 16/17)")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--stop-at", default=None, help="stop at HH:MM UTC")
    ap.add_argument("--ckpt-minutes", type=float, default=5.0)
    ap.add_argument("--log-dir", default=None, help="folder of encoder_log.csv (default: next to --ckpt)")
    ap.add_argument("--log-every", type=int, default=50, help="progress line on stderr every N steps")
    ap.add_argument("--eval", action="store_true", help="evaluate the encoder of --model on the held-out clips")
    ap.add_argument("--json", default=None, help="with --eval: also write the metrics to this JSON file")
    ap.add_argument("--clips", default=None, metavar="X.npy",
                    help="with --eval: evaluate on these normalised windows (N, 4, J, T) instead of the held-out "
                         "clips, e.g. the <stem>.target.npy that `modi invert` writes for a BVH from another source")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    torch.set_flush_denormal(True)
    if a.mask is not None:
        try:
            mf.parse_mask(a.mask)
        except ValueError as e:
            raise SystemExit(str(e))
    if a.eval:
        _run_eval(a)
        return
    if not a.out:
        raise SystemExit("--out is required for training")
    if os.path.abspath(a.out) == os.path.abspath(a.model):
        raise SystemExit(f"--out {a.out} is the input --model; write the result to another file")
    gen_tensors, meta = read_model_checked(a.model)
    gen_tensors = {k: v for k, v in gen_tensors.items() if not k.startswith("encoder.")}
    gen_meta = {k: v for k, v in meta.items() if k != "encoder"}
    gen_meta["version"] = mf.content_version(gen_meta)
    model_hash = file_sha256(a.model)
    ckpt = Path(a.ckpt or (a.out + ".enc_ckpt.pt"))
    ck = load_encoder_checkpoint(ckpt) if ckpt.is_file() and not a.fresh else None
    cfg = dict(ck["config"]) if ck else default_config()
    if ck and ck.get("model_sha256") != model_hash:
        raise SystemExit(f"{ckpt}: was trained against another generator file (sha256 {ck.get('model_sha256')}), "
                         f"{a.model} has {model_hash}; use --fresh")
    over = {"hidden": a.hidden, "batch": a.batch, "lr": a.lr, "seed": a.seed, "mask": a.mask,
            "channels": [int(v) for v in a.channels.split(",")] if a.channels else None}
    for k, v in over.items():
        if v is None:
            continue
        if ck and v != cfg[k]:
            raise SystemExit(f"{ckpt}: checkpoint has {k} = {cfg[k]!r}, the command line {v!r}; use --fresh")
        cfg[k] = v
    data = _load_data(a)
    train_x = clips_for_model(data, meta, "train")
    G = load_generator(gen_tensors, meta)
    tr = EncoderTrainer(G, meta, train_x, cfg)
    init_note = ""
    if ck:
        tr.load_state_dict(ck)
        print(f"resumed {ckpt} at step {tr.step_i}", file=sys.stderr)
        init_note = ck.get("init_note", "")
    elif a.init_from:
        init_tensors, init_meta = read_model_checked(a.init_from)
        enc = init_meta.get("encoder")
        if not enc:
            raise SystemExit(f"--init-from {a.init_from}: the file has no encoder")
        for k in ("channels", "hidden", "stop_level", "keep_convs"):
            if enc[k] != tr.cfg[k]:
                raise SystemExit(f"--init-from {a.init_from}: encoder {k} = {enc[k]!r}, this run has {tr.cfg[k]!r}")
        tr.E.load_export_tensors({k: v for k, v in init_tensors.items() if k.startswith("encoder.")})
        prev = enc.get("training", {}).get("iterations", 0)
        init_note = f"warm start from the encoder of {Path(a.init_from).name} ({prev} iterations)"
        print(init_note, file=sys.stderr)
    log_dir = Path(a.log_dir) if a.log_dir else ckpt.parent
    stop_t = parse_stop_at(a.stop_at)
    stop = {"flag": False}

    def on_signal(signum, frame):  # finish the current step, then save and exit
        stop["flag"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    n_params = sum(p.numel() for p in tr.E.parameters())
    print(f"encoder config {json.dumps(tr.cfg)}; {n_params} parameters; {len(train_x)} training clips; "
          f"generator {a.model}", file=sys.stderr)
    extra = {"model": a.model, "model_sha256": model_hash, "init_note": init_note}

    def save_all():
        tr.save(ckpt, extra)
        write_log(tr.history, log_dir / "encoder_log.csv")

    last_ck = t_prev = t_rate = time.time()
    n_since = 0
    while not (stop["flag"] or (a.iters is not None and tr.step_i >= a.iters)
               or (stop_t is not None and time.time() >= stop_t)):
        if time.time() - last_ck > a.ckpt_minutes * 60:
            save_all()
            last_ck = t_prev = time.time()
        log = tr.step()
        now = time.time()
        tr.wall += now - t_prev
        t_prev = now
        log["time_s"] = round(tr.wall, 2)
        tr.history.append(log)
        n_since += 1
        if tr.step_i % a.log_every == 0:
            rate = n_since / max(now - t_rate, 1e-9)
            n_since, t_rate = 0, now
            print(f"step {tr.step_i} {rate:.2f} it/s loss {log['loss']:.4f} rec {log['rec']:.4f} pos "
                  f"{log['pos']:.3f} contact {log['contact']:.4f} glob {log['glob']:.4f}", file=sys.stderr,
                  flush=True)
    save_all()
    training = {"iterations": tr.step_i, "mask": tr.cfg["mask"],
                "data": f"{Path(a.data).name}: training split only ({len(train_x)} clips)",
                "batch": tr.cfg["batch"], "weights": tr.cfg["weights"], "lr": tr.cfg["lr"],
                "wall_time_s": round(tr.wall, 1),
                "notes": "modi_py.train_encoder: official encoder losses against the frozen generator of this file"
                         + (f"; {init_note}" if init_note else "")}
    write_encoder_model(a.out, gen_tensors, gen_meta, tr.E, training)
    print(f"saved {ckpt} at step {tr.step_i}; wrote {a.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
