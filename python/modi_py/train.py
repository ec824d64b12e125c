"""MoDi GAN trainer (CPU or CUDA), resumable, on the prepared Bandai clips (`modi_py.dataset`).

Losses and schedule follow the official `train.py` (spec §4.3):
- D: softplus(-D(real)) + softplus(D(fake)); lazy R1 (gamma 10) every 16 steps: (10/2) * 16 * mean_b sum (dD/dx)^2.
- G: softplus(-D(G(z))) + 1 * contact consistency (v2: mean(c_hat[..,1:] * |p_foot(t+1) - p_foot(t)|), foot
  positions in cm from edge-FK of the un-normalised output, c_hat = sigmoid(12 (x_c - 0.5)))
  + 0.01 * encourage contact (-mean log c_hat); lazy path length every 4 steps on batch/2 (weight 2 * 4, decay 0.01).
- Adam with lazy ratios: G lr 0.002*4/5, betas (0, 0.99^(4/5)); D lr 0.002*16/17, betas (0, 0.99^(16/17)).
- EMA of G: decay 0.5^(32/10000) per step at batch 16, i.e. 0.5^(2*B/10000) for batch B (same half-life in samples).
- style mixing probability 0.9 (inject index uniform in [1, n_latent-1]).

State (one file, written atomically every --ckpt-minutes, on SIGTERM/SIGINT and at the end): G, D, G_ema, both
optimisers, step, path-length mean, torch / numpy / python RNG states, the config and the dataset tables needed for
export. Adam's first moment is not stored: with beta1 = 0 it is overwritten by the next gradient before being read,
so resuming without it is exact (and the checkpoint ~25 % smaller).

Data parallel (torchrun / DistributedDataParallel, gloo on CPU, nccl on CUDA): the global batch `batch` is split
evenly over the ranks, G and D are wrapped in DDP (gradients averaged = the gradient of the global-batch mean loss),
the path-length mean is all-reduced so every rank holds the same state, rank 0 keeps the checkpointed RNG streams
(ranks > 0 are reseeded from (seed, step, rank)), writes logs and checkpoints, and a MAX all-reduce of the stop/save
flags makes every rank stop or save at the same step.

Usage:
  python3 -m modi_py.train --data runs/data --ckpt training/checkpoint.pt --channels 64,32,32,16,16 \
      --stop-at 05:45 --export assets/default.modi.safetensors
  python3 -m torch.distributed.run --nproc_per_node 2 -m modi_py.train --threads 1 ...   (same flags, 2 ranks)
  (resume: the same command; an existing --ckpt is continued unless --fresh is given)
"""
from __future__ import annotations

import argparse
import copy
import csv
import io
import json
import math
import os
import platform
import random
import signal
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch.nn.parallel import DistributedDataParallel

from .atomic import atomic_open, atomic_path
from .hierarchy import build_hierarchy
from .nets import Discriminator, Generator, decode_positions

FRAMES = [4, 8, 16, 32, 64]
PROVENANCE_SOURCE = "Bandai Namco Research Motion Dataset (BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset)"
LICENCE = ("CC BY-NC 4.0 (non-commercial; attribution: Bandai Namco Research Motion Dataset, "
           "Bandai Namco Research Inc.). Weights trained on it inherit the non-commercial licence.")


def default_config() -> dict:
    """Training configuration (JSON-serialisable); every key can be overridden from the command line."""
    return {"channels": [64, 32, 32, 16, 16], "frames": FRAMES, "batch": 16, "latent": 512, "n_mlp": 8,
            "g_lr": 0.002, "d_lr": 0.002, "r1": 10.0, "d_reg_every": 16, "g_reg_every": 4,
            "path_regularize": 2.0, "path_batch_shrink": 2, "mixing": 0.9, "foot_weight": 1.0,
            "encourage_weight": 0.01, "seed": 0}


class Trainer:
    """Holds networks, optimisers and data; `step()` runs one official training iteration.

    With `world > 1` (an initialised torch.distributed process group) this object is one rank: it draws
    `batch // world` samples per step, and G / D are trained through DistributedDataParallel wrappers
    (`G_train`, `D_train`); the plain modules `G`, `D` stay the ones that are checkpointed and exported."""

    def __init__(self, cfg: dict, data: dict, device: str = "cpu", rank: int = 0, world: int = 1,
                 fast: bool = True):
        self.cfg, self.device = cfg, torch.device(device)
        if world < 1 or not 0 <= rank < world:
            raise ValueError(f"rank {rank} of world {world}")
        if cfg["batch"] % world or cfg["batch"] // world < 2:
            raise ValueError(f"batch {cfg['batch']} must split into >= 2 samples on each of the {world} ranks")
        self.rank, self.world = rank, world
        self.local_batch = cfg["batch"] // world
        self.names, self.parents = list(data["names"]), [int(p) for p in data["parents"]]
        self.feet = [self.names.index(n) for n in ("Foot_L", "Foot_R")]
        self.levels = build_hierarchy(self.parents, self.feet)
        torch.manual_seed(cfg["seed"])
        random.seed(cfg["seed"])
        np.random.seed(cfg["seed"])
        C, Fr = cfg["channels"], cfg["frames"]
        self.G = Generator(self.levels, C, Fr, cfg["latent"], cfg["n_mlp"],
                           time_padding=cfg.get("time_padding", "zeros")).to(self.device)
        self.D = make_discriminator(self.levels, cfg).to(self.device)
        self.G_ema = copy.deepcopy(self.G).eval()
        for p in self.G_ema.parameters():
            p.requires_grad_(False)
        g_ratio = cfg["g_reg_every"] / (cfg["g_reg_every"] + 1)
        d_ratio = cfg["d_reg_every"] / (cfg["d_reg_every"] + 1)
        self.g_optim = torch.optim.Adam(self.G.parameters(), lr=cfg["g_lr"] * g_ratio,
                                        betas=(0 ** g_ratio, 0.99 ** g_ratio))
        self.d_optim = torch.optim.Adam(self.D.parameters(), lr=cfg["d_lr"] * d_ratio,
                                        betas=(0 ** d_ratio, 0.99 ** d_ratio))
        self.ema_decay = 0.5 ** (2 * cfg["batch"] / 10000)
        self.set_fast(fast)
        if world > 1:
            ids = [self.device.index] if self.device.type == "cuda" else None
            # broadcast_buffers=False: the nets have no running buffers; DDP broadcasts rank 0's parameters now
            self.G_train = DistributedDataParallel(self.G, device_ids=ids, broadcast_buffers=False)
            self.D_train = DistributedDataParallel(self.D, device_ids=ids, broadcast_buffers=False)
            self.G_ema.load_state_dict(self.G.state_dict())
        else:
            self.G_train, self.D_train = self.G, self.D
        self.train = torch.as_tensor(data["train"]).to(self.device)
        self.mean = torch.as_tensor(np.asarray(data["mean"]), dtype=torch.float32, device=self.device)
        self.std = torch.as_tensor(np.asarray(data["std"]), dtype=torch.float32, device=self.device)
        self.offsets = torch.as_tensor(np.asarray(data["offsets"]), dtype=torch.float32, device=self.device)
        self.contact_ent = self.levels[-1].contact_entities
        self.data_tables = {k: np.asarray(data[k]).tolist() for k in ("mean", "std", "offsets")}
        self.data_tables["names"], self.data_tables["parents"] = self.names, self.parents
        self.data_tables["fps"] = float(np.asarray(data.get("fps", 30.0)))
        self.step_i = 0
        self.pl_mean = torch.zeros((), device=self.device)
        self.wall = 0.0
        self.history: list[dict] = []
        self.hardware = ""
        self.hardware_prev = ""

    def set_fast(self, fast: bool) -> None:
        """Select the step implementation; both compute the same iteration (equal to float32 rounding, tested in
        `test_train.py::test_fast_step_equals_legacy_step`, measured by `--benchmark`):
        - fast: fused Adam kernels, the EMA as one multi-tensor lerp, D on fake and real as ONE batch (minibatch
          stddev still taken over each half, so its groups are those of two separate calls);
        - legacy: the original step (per-parameter Adam loop, per-parameter EMA, two D calls)."""
        self.fast = bool(fast)
        for opt in (self.g_optim, self.d_optim):
            for group in opt.param_groups:
                group["fused"] = True if self.fast else None
                group["foreach"] = None

    # -- pieces ------------------------------------------------------------------------------------------------
    def noise(self, batch: int) -> list[torch.Tensor]:
        if random.random() < self.cfg["mixing"]:
            return [torch.randn(batch, self.cfg["latent"], device=self.device) for _ in range(2)]
        return [torch.randn(batch, self.cfg["latent"], device=self.device)]

    def foot_losses(self, fake: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(contact consistency, encourage contact) of a normalised batch (B, 4, J, T)."""
        foot = decode_positions(fake, self.mean, self.std, self.offsets, self.parents, only=self.feet)  # (B,2,T,3) cm
        v = (foot[:, :, 1:] - foot[:, :, :-1]).norm(dim=-1)  # (B, 2, T-1) cm/frame
        logit = 12 * (fake[:, 0, self.contact_ent] - 0.5)  # (B, 2, T)
        c = torch.sigmoid(logit)
        return (c[..., 1:] * v).mean(), -F.logsigmoid(logit).mean()

    def real_batch(self) -> torch.Tensor:
        idx = torch.randint(self.train.shape[0], (self.local_batch,), device=self.device)
        return self.train[idx]

    def reseed_rank(self) -> None:
        """Ranks > 0 draw their own noise and real batches: seed their RNGs from (seed, step, rank). Rank 0 keeps
        the stream restored from the checkpoint (so a 1-rank run is unchanged)."""
        if self.rank == 0:
            return
        s = (self.cfg["seed"] * 1_000_003 + self.step_i * 7919 + self.rank) % (2 ** 31)
        torch.manual_seed(s)
        random.seed(s)
        np.random.seed(s)

    def _global_mean(self, x: torch.Tensor) -> torch.Tensor:
        """Mean of a detached scalar over the ranks (itself when world == 1)."""
        if self.world == 1:
            return x
        y = x.detach().clone()
        dist.all_reduce(y)
        return y / self.world

    def accumulate(self) -> None:
        """G_ema <- decay * G_ema + (1 - decay) * G."""
        with torch.no_grad():
            if self.fast:  # pe + (1 - decay) (p - pe), one multi-tensor kernel
                torch._foreach_lerp_(list(self.G_ema.parameters()), list(self.G.parameters()), 1 - self.ema_decay)
                return
            for pe, p in zip(self.G_ema.parameters(), self.G.parameters()):
                pe.mul_(self.ema_decay).add_(p, alpha=1 - self.ema_decay)

    # -- one iteration -----------------------------------------------------------------------------------------
    def step(self) -> dict:
        """One iteration on this rank's share of the batch; returns this rank's losses (see `reduce_log`)."""
        cfg, G, D, Gt, Dt = self.cfg, self.G, self.D, self.G_train, self.D_train
        B = self.local_batch
        i = self.step_i
        log = {"step": i}
        real = self.real_batch()
        # D step (G frozen)
        with torch.no_grad():
            fake = G(self.noise(B))
        if self.fast:
            fake_pred, real_pred = Dt(torch.cat([fake, real]), stddev_splits=2).chunk(2)
        else:
            fake_pred, real_pred = Dt(fake), Dt(real)
        d_loss = F.softplus(-real_pred).mean() + F.softplus(fake_pred).mean()
        self.d_optim.zero_grad(set_to_none=True)
        d_loss.backward()
        self.d_optim.step()
        log.update(d=d_loss.item(), real_score=real_pred.mean().item(), fake_score=fake_pred.mean().item())
        if i % cfg["d_reg_every"] == 0:
            real.requires_grad_(True)
            rp = Dt(real)
            g, = torch.autograd.grad(rp.sum(), real, create_graph=True)
            r1 = g.pow(2).reshape(B, -1).sum(1).mean()
            self.d_optim.zero_grad(set_to_none=True)
            (cfg["r1"] / 2 * r1 * cfg["d_reg_every"] + 0 * rp[0]).sum().backward()
            self.d_optim.step()
            log["r1"] = r1.item()
        # G step (D frozen: called as the plain module, so its DDP reducer expects no gradients)
        for p in D.parameters():
            p.requires_grad_(False)
        fake = Gt(self.noise(B))
        g_loss = F.softplus(-D(fake)).mean()
        fc, enc = self.foot_losses(fake)
        total = g_loss + cfg["foot_weight"] * fc + cfg["encourage_weight"] * enc
        self.g_optim.zero_grad(set_to_none=True)
        total.backward()
        self.g_optim.step()
        log.update(g=g_loss.item(), foot_contact=fc.item(), encourage=enc.item())
        if i % cfg["g_reg_every"] == 0:
            pb = max(1, cfg["batch"] // cfg["path_batch_shrink"] // self.world)
            fake, wp = Gt(self.noise(pb), return_latents=True)
            noise = torch.randn_like(fake) / math.sqrt(fake.shape[2] * fake.shape[3])
            g, = torch.autograd.grad((fake * noise).sum(), wp, create_graph=True)
            pl = torch.sqrt(g.pow(2).sum(2).mean(1))
            pl_batch = pl.mean()
            if self.world > 1:  # the value of the global mean, the gradient of this rank's share
                pl_batch = pl_batch + (self._global_mean(pl_batch) - pl_batch).detach()
            pl_mean = self.pl_mean + 0.01 * (pl_batch - self.pl_mean)
            pl_pen = (pl - pl_mean).pow(2).mean()
            self.pl_mean = pl_mean.detach()
            self.g_optim.zero_grad(set_to_none=True)
            (cfg["path_regularize"] * cfg["g_reg_every"] * pl_pen + 0 * fake[0, 0, 0, 0]).backward()
            self.g_optim.step()
            log.update(path=pl_pen.item(), path_mean=self.pl_mean.item())
        for p in D.parameters():
            p.requires_grad_(True)
        self.accumulate()
        self.step_i += 1
        return log

    def reduce_log(self, log: dict) -> dict:
        """The losses of one step averaged over the ranks (every rank logs the same keys at the same step)."""
        if self.world == 1:
            return log
        keys = [k for k in log if k != "step"]
        v = torch.tensor([float(log[k]) for k in keys], dtype=torch.float64, device=self.device)
        dist.all_reduce(v)
        v /= self.world
        return {"step": log["step"], **{k: float(x) for k, x in zip(keys, v.tolist())}}

    # -- state ---------------------------------------------------------------------------------------------------
    @staticmethod
    def _optim_state(opt: torch.optim.Optimizer) -> dict:
        sd = copy.deepcopy(opt.state_dict())
        for st in sd["state"].values():
            st.pop("exp_avg", None)  # beta1 = 0: overwritten by the next gradient before it is read
        return sd

    @staticmethod
    def _load_optim(opt: torch.optim.Optimizer, sd: dict) -> None:
        group_impl = (opt.param_groups[0].get("fused"), opt.param_groups[0].get("foreach"))
        sd = copy.deepcopy(sd)
        for st in sd["state"].values():
            if "exp_avg_sq_q8" in st:  # compact checkpoint: 8-bit log-coded second moments
                st["exp_avg_sq"] = dequantise_log8(st.pop("exp_avg_sq_q8"))
            if "exp_avg" not in st:
                st["exp_avg"] = torch.zeros_like(st["exp_avg_sq"])
        opt.load_state_dict(sd)
        for group in opt.param_groups:  # the implementation is this trainer's choice, not the checkpoint's
            group["fused"], group["foreach"] = group_impl

    def state_dict(self) -> dict:
        return {"format": "modi-train-checkpoint", "version": 1, "config": self.cfg,
                "G": self.G.state_dict(), "D": self.D.state_dict(), "G_ema": self.G_ema.state_dict(),
                "g_optim": self._optim_state(self.g_optim), "d_optim": self._optim_state(self.d_optim),
                "step": self.step_i, "pl_mean": self.pl_mean.item(), "wall_s": self.wall,
                "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate(),
                        "cuda": torch.cuda.get_rng_state_all() if self.device.type == "cuda" else None},
                "data": self.data_tables, "history": self.history, "hardware": self.hardware}

    def load_state_dict(self, ck: dict, ema_model: Path | None = None) -> None:
        """Restore everything. A slim checkpoint (no G_ema, see `slim_checkpoint`) needs the model file exported
        from the same step: G_ema is rebuilt from its tensors (exact up to one float32 rounding per weight)."""
        self.G.load_state_dict(ck["G"])
        self.D.load_state_dict(ck["D"])
        if "G_ema" in ck:
            self.G_ema.load_state_dict(ck["G_ema"])
        else:
            from .model_format import read_model
            path = Path(ema_model or ck["g_ema_model"])
            tensors, meta = read_model(str(path))
            if int(meta["provenance"].get("iterations", -1)) != int(ck["step"]):
                raise ValueError(f"{path}: exported at iteration {meta['provenance'].get('iterations')}, "
                                 f"the slim checkpoint is at step {ck['step']}; G_ema cannot be rebuilt")
            check_model_padding(ck, meta, path)  # (this run's padding may differ: cfg is the resumed one's)
            self.G_ema.load_export_tensors(tensors)
        self._load_optim(self.g_optim, ck["g_optim"])
        self._load_optim(self.d_optim, ck["d_optim"])
        self.step_i = int(ck["step"])
        self.pl_mean = torch.tensor(float(ck["pl_mean"]), device=self.device)
        self.wall = float(ck.get("wall_s", 0.0))
        self.hardware_prev = ck.get("hardware", "")
        if "history" in ck:
            self.history = list(ck["history"])
        else:  # compact checkpoint: the loss history is the CSV log written beside it
            self.history = read_log(Path(ck["history_csv"]), self.step_i)
        r = ck["rng"]
        torch.set_rng_state(r["torch"])
        np.random.set_state(r["numpy"])
        random.setstate(r["python"])
        if r.get("cuda") is not None and self.device.type == "cuda":
            torch.cuda.set_rng_state_all(r["cuda"])

    def save(self, path: Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            torch.save(self.state_dict(), tmp)


LOG8_LEVELS = 254  # codes 1..255 span [log2 min, log2 max] of one tensor's positive values; code 0 is exactly 0


def quantise_log8(v: torch.Tensor) -> dict:
    """Non-negative tensor -> 8-bit codes on a per-tensor log2 scale (`dequantise_log8` inverts it). The relative
    error of every positive value is at most 2^(range / (2 * 254)) - 1 for its tensor's log2 range (Adam's second
    moments here span <= 34 octaves: <= 4.8 %)."""
    v = v.detach().to(torch.float64).cpu()
    if (v < 0).any() or not torch.isfinite(v).all():
        raise ValueError("quantise_log8 takes finite non-negative values")
    pos = v > 0
    lo = hi = 0.0
    codes = torch.zeros(v.shape, dtype=torch.uint8)
    if pos.any():
        lv = torch.log2(v[pos])
        lo, hi = float(lv.min()), float(lv.max())
        span = max(hi - lo, 1e-30)
        codes[pos] = (1 + torch.round((lv - lo) / span * LOG8_LEVELS)).to(torch.uint8)
    return {"codes": codes, "log2_lo": lo, "log2_hi": hi}


def dequantise_log8(q: dict) -> torch.Tensor:
    """Inverse of `quantise_log8` (float32)."""
    c = q["codes"].to(torch.float64)
    lo, hi = float(q["log2_lo"]), float(q["log2_hi"])
    v = torch.exp2(lo + (c - 1) / LOG8_LEVELS * (hi - lo))
    return torch.where(c > 0, v, torch.zeros_like(v)).to(torch.float32)


def slim_checkpoint(ck: dict, model_path: str, history_csv: str | None = None) -> dict:
    """The compact copy that is committed (training/checkpoint.pt, < 20 MiB): without G_ema (rebuilt on resume
    from the model file exported at the same step, `model_path`, stored relative as given) and, when
    `history_csv` is given, without the loss history (read back from that CSV log on resume) and with Adam's
    second moments coded in 8 bits (`quantise_log8`, <= 4.8 % relative). G, D, step, RNG streams and the
    path-length mean stay exact; the moment rounding is a perturbation of the step sizes that Adam forgets with
    beta2 = 0.99 (half-life ~90 iterations)."""
    out = {k: v for k, v in ck.items() if k != "G_ema"}
    out["g_ema_model"] = str(model_path)
    if history_csv is not None:
        out.pop("history", None)
        out["history_csv"] = str(history_csv)
        for name in ("g_optim", "d_optim"):
            sd = copy.deepcopy(ck[name])
            for st in sd["state"].values():
                st.pop("exp_avg", None)
                st["exp_avg_sq_q8"] = quantise_log8(st.pop("exp_avg_sq"))
            out[name] = sd
    return out


def write_slim(ck: dict, model_path: str, slim_path: Path) -> None:
    """Write the compact checkpoint `slim_path` and its loss log `<slim_path dir>/train_log.csv` (both atomically)
    for the full checkpoint `ck`, whose G_ema was exported to `model_path`."""
    slim_path = Path(slim_path)
    slim_path.parent.mkdir(parents=True, exist_ok=True)
    csv_path = slim_path.parent / "train_log.csv"
    write_log(ck["history"], csv_path, None)
    with atomic_path(slim_path) as tmp:
        torch.save(slim_checkpoint(ck, model_path, str(csv_path)), tmp)


LOG_KEYS = ["step", "time_s", "d", "g", "real_score", "fake_score", "r1", "path", "path_mean", "foot_contact",
            "encourage"]


def read_log(csv_path: Path, steps: int) -> list[dict]:
    """The loss history of the first `steps` iterations from a CSV written by `write_log` (empty cells = keys that
    step did not log). Raises if the log does not cover them."""
    hist: list[dict] = []
    with open(csv_path, newline="") as f:
        for row in csv.DictReader(f):
            st = int(row["step"])
            if st >= steps:
                break
            hist.append({"step": st, **{k: float(v) for k, v in row.items() if k != "step" and v not in ("", None)}})
    if len(hist) != steps or (hist and hist[-1]["step"] != steps - 1):
        raise ValueError(f"{csv_path}: holds {len(hist)} logged steps, the checkpoint is at step {steps}")
    return hist


def load_checkpoint(path: Path) -> dict:
    """torch.load a trainer checkpoint on CPU (our own files: numpy RNG state needs weights_only=False)."""
    ck = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(ck, dict) or ck.get("format") != "modi-train-checkpoint":
        raise ValueError(f"{path}: not a modi trainer checkpoint (missing format 'modi-train-checkpoint')")
    return ck


def hardware_string(device: str) -> str:
    if device.startswith("cuda") and torch.cuda.is_available():
        return torch.cuda.get_device_name(0)
    model = platform.processor() or "cpu"
    try:
        for ln in Path("/proc/cpuinfo").read_text().splitlines():
            if ln.startswith("model name"):
                model = ln.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, torch {torch.__version__}, {torch.get_num_threads()} threads"


def export(ck: dict, path: Path, name: str = "bandai-small", extra_provenance: dict | None = None) -> None:
    """Write G_ema of a checkpoint in our model format (MODEL_FORMAT.md) with provenance."""
    from .model_format import write_model
    tensors, meta = export_generator(ck, name, extra_provenance)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_model(str(path), tensors, meta)


def checkpoint_levels(ck: dict) -> list:
    """The pooling hierarchy of a trainer checkpoint's skeleton (feet Foot_L / Foot_R, as the Trainer builds it)."""
    d = ck["data"]
    return build_hierarchy(d["parents"], [d["names"].index(n) for n in ("Foot_L", "Foot_R")])


def make_discriminator(levels: list, cfg: dict) -> Discriminator:
    """The trainer's D for a configuration: the config's channels and frames, the official n_inplace 2 and
    minibatch-stddev group 4 (`Trainer` and `checkpoint_discriminator` both build it here)."""
    return Discriminator(levels, cfg["channels"], cfg["frames"])


def checkpoint_discriminator(ck: dict) -> Discriminator:
    """The checkpoint's D, built exactly as `Trainer` builds it (`make_discriminator`) and loaded from ck['D']."""
    D = make_discriminator(checkpoint_levels(ck), ck["config"])
    D.load_state_dict(ck["D"])
    return D


def export_generator(ck: dict, name: str = "bandai-small", extra_provenance: dict | None = None) -> tuple:
    """G_ema of a checkpoint as our model format's (tensors: name -> float32 torch tensor, meta) with provenance
    (what `export` writes)."""
    cfg, d = ck["config"], ck["data"]
    levels = build_hierarchy(d["parents"], [d["names"].index(n) for n in ("Foot_L", "Foot_R")])
    G = Generator(levels, cfg["channels"], cfg["frames"], cfg["latent"], cfg["n_mlp"],
                  time_padding=checkpoint_time_padding(ck))
    G.load_state_dict(ck["G_ema"])
    prov = {"source": "modi_py.train (this repository), G_ema", "training_data": PROVENANCE_SOURCE,
            "licence": LICENCE, "iterations": int(ck["step"]), "batch": cfg["batch"],
            "wall_time_s": round(float(ck.get("wall_s", 0.0)), 1), "hardware": ck.get("hardware", ""),
            "config": cfg, "notes": "reduced channels, CPU training; see assets/README.md"}
    prov.update(extra_provenance or {})
    # the G's own channels, frames, latent, mapping layers and time padding (replicate: key + version 4)
    meta = G.make_meta(name=name, joint_names=d["names"], parents=d["parents"], offsets=d["offsets"],
                       offset_unit="cm", fps=d["fps"], foot_joints=["Foot_L", "Foot_R"], mean=d["mean"],
                       std=d["std"], provenance=prov)
    return G.export_tensors(), meta


def checkpoint_time_padding(ck: dict) -> str:
    """The generator time padding a trainer checkpoint was trained with: its config's "time_padding" ("zeros"
    when the key is absent, as in checkpoints written before the option existed)."""
    return ck["config"].get("time_padding", "zeros")


def check_model_padding(ck: dict, meta: dict, path) -> None:
    """Raise ValueError when the model file `path` (metadata `meta`) and the trainer checkpoint `ck` disagree on
    the generator's time padding (a model file exported from the checkpoint has the checkpoint's padding)."""
    from .model_format import ModelFormatError, time_padding
    try:
        file_tp = time_padding(meta)
    except ModelFormatError as e:
        raise ValueError(f"{path}: {e}") from e
    ck_tp = checkpoint_time_padding(ck)
    if file_tp != ck_tp:
        raise ValueError(f"{path}: the model file's generator pads time with {file_tp!r} (metadata 'time_padding'), "
                         f"the checkpoint's with {ck_tp!r} (config 'time_padding'): the file was not exported from "
                         "this checkpoint")


def write_csv_atomic(rows: list[dict], keys: list[str], csv_path: Path) -> None:
    """rows as CSV with the columns `keys` (others ignored), written to a temporary file and renamed into place."""
    csv_path = Path(csv_path)
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def write_log(history: list[dict], csv_path: Path, png_path: Path | None) -> None:
    """CSV of the per-step losses (atomically) and, if png_path, a loss plot (matplotlib, Agg)."""
    if not history:
        return
    write_csv_atomic(history, LOG_KEYS, csv_path)
    if png_path is None:
        return
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def smooth(steps, vals, n=50):
        s = np.array([a for a, b in zip(steps, vals) if b is not None and b == b], dtype=float)
        v = np.array([b for b in vals if b is not None and b == b], dtype=float)
        if len(v) > n:
            k = np.ones(n) / n
            v = np.convolve(v, k, mode="valid")
            s = s[n - 1:]
        return s, v

    fig, ax = plt.subplots(2, 2, figsize=(11, 7))
    steps = [h["step"] for h in history]
    for a, keys_, title in ((ax[0, 0], ["d", "g"], "adversarial losses"),
                            (ax[0, 1], ["real_score", "fake_score"], "D scores"),
                            (ax[1, 0], ["foot_contact", "encourage"], "foot losses"),
                            (ax[1, 1], ["r1", "path"], "regularisers")):
        for k in keys_:
            st = [h["step"] for h in history if k in h]
            vals = [h[k] for h in history if k in h]
            if vals:
                a.plot(*smooth(st, vals), label=k)
        a.set_title(title)
        a.set_xlabel("iteration")
        a.legend()
        if keys_[0] == "r1":
            a.set_yscale("log")
    fig.suptitle(f"MoDi training, {steps[-1] + 1} iterations (moving average over 50)")
    fig.tight_layout()
    with atomic_path(png_path) as tmpp:
        fig.savefig(tmpp, dpi=90, format="png")  # PNG whatever png_path's suffix (an explicit format: no name appended)
        plt.close(fig)


def parse_stop_at(s: str | None) -> float | None:
    """'HH:MM' UTC today (or tomorrow if already past) -> unix time; None passes through."""
    if not s:
        return None
    now = datetime.now(timezone.utc)
    hh, mm = (int(v) for v in s.split(":"))
    t = now.replace(hour=hh, minute=mm, second=0, microsecond=0)
    ts = t.timestamp()
    return ts + 86400 if ts < now.timestamp() - 60 else ts


def benchmark(tr: Trainer, n: int, hw: str, rounds: int = 4, warmup: int = 10) -> dict:
    """Time `n` iterations of each step implementation on this trainer (interleaved: `rounds` rounds of n/rounds
    fast then n/rounds legacy iterations, so load changes hit both alike); rank 0 prints a table. Returns
    {"fast": it/s, "legacy": it/s}. The trainer's state moves on (nothing is saved)."""
    per = max(1, n // rounds)
    spent = {True: 0.0, False: 0.0}
    for fast in (True, False):
        tr.set_fast(fast)
        for _ in range(warmup):
            tr.reduce_log(tr.step())
    for _ in range(rounds):
        for fast in (True, False):
            tr.set_fast(fast)
            t0 = time.perf_counter()
            for _ in range(per):
                tr.reduce_log(tr.step())  # the same per-step all-reduce as training
            spent[fast] += time.perf_counter() - t0
    tr.set_fast(True)
    rate = {"fast": rounds * per / spent[True], "legacy": rounds * per / spent[False]}
    if tr.rank == 0:
        print(f"benchmark: {rounds * per} iterations each, batch {tr.cfg['batch']}, channels {tr.cfg['channels']}, "
              f"{hw}")
        print("| step | it/s |\n|---|---|")
        print(f"| fast (default) | {rate['fast']:.2f} |\n| legacy | {rate['legacy']:.2f} |")
        print(f"fast / legacy = {rate['fast'] / rate['legacy']:.2f}x", flush=True)
    return rate


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Train MoDi on the prepared Bandai clips (resumable).")
    ap.add_argument("--data", default="runs/data", help="dataset cache (folder or .npz) from modi_py.dataset")
    ap.add_argument("--data-dir", default=None, help="build the cache from this data dir if it is missing "
                                                     "(default $MODI_DATA_DIR)")
    ap.add_argument("--ckpt", default="training/checkpoint.pt", help="checkpoint path (resumed if it exists)")
    ap.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint")
    ap.add_argument("--config", default=None, help="JSON file overriding default_config() keys (e.g. "
                                                   "training/config.json); ignored when resuming")
    ap.add_argument("--channels", default=None, help="comma list coarse->fine, e.g. 64,32,32,16,16")
    ap.add_argument("--batch", type=int, default=None)
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--time-padding", choices=["zeros", "replicate"], default=None,
                    help="G's padding in time: zeros (official, the default) or replicate (issue-9 ablation of the "
                         "clip-edge jerk; --export then writes the model format's \"time_padding\": \"replicate\", "
                         "version 4); may change on resume")
    ap.add_argument("--iters", type=int, default=None, help="stop after this many total iterations")
    ap.add_argument("--stop-at", default=None, help="stop at HH:MM UTC")
    ap.add_argument("--ckpt-minutes", type=float, default=3.0)
    ap.add_argument("--log-dir", default=None, help="CSV + loss PNG folder (default: next to --ckpt)")
    ap.add_argument("--plot", default=None, help="loss plot PNG path (default <log-dir>/loss.png)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--slim-ckpt", default=None, help="with --export: also write the compact checkpoint (no G_ema, "
                                                      "rebuilt from the --export file on resume; 8-bit Adam moments; "
                                                      "loss history in train_log.csv beside it) to this path")
    ap.add_argument("--ema-model", default=None, help="model file to rebuild G_ema from when --ckpt is slim "
                                                      "(default: the path recorded in the checkpoint)")
    ap.add_argument("--export", default=None, help="write G_ema in our model format to this path at the end")
    ap.add_argument("--benchmark", type=int, default=None, metavar="N",
                    help="write nothing: time N iterations of the fast step and N of the legacy step (interleaved "
                         "in 4 rounds, after 10 warm-up iterations each) from the --ckpt state or a fresh one, "
                         "print it/s for both and their ratio")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    torch.set_flush_denormal(True)  # denormal floats are very slow on CPU; this only affects values < 1e-38
    world, rank = int(os.environ.get("WORLD_SIZE", "1")), int(os.environ.get("RANK", "0"))
    device = a.device
    if world > 1:  # launched by torchrun: one process per rank
        if device.startswith("cuda"):
            local = int(os.environ.get("LOCAL_RANK", "0"))
            torch.cuda.set_device(local)
            device = f"cuda:{local}"
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    ckpt = Path(a.ckpt)
    resume = ckpt.is_file() and not a.fresh
    ck = load_checkpoint(ckpt) if resume else None
    cfg = dict(ck["config"]) if ck else default_config()
    if a.config and not ck:
        user = json.loads(Path(a.config).read_text())
        cfg.update({k: v for k, v in user.items() if k in cfg})
    if a.channels:
        ch = [int(v) for v in a.channels.split(",")]
        if ck and ch != cfg["channels"]:
            raise SystemExit(f"{ckpt}: checkpoint has channels {cfg['channels']}, --channels {ch}; use --fresh")
        cfg["channels"] = ch
    if a.batch:
        if ck and a.batch != cfg["batch"]:
            raise SystemExit(f"{ckpt}: checkpoint has batch {cfg['batch']}; use --fresh to change it")
        cfg["batch"] = a.batch
    if a.seed is not None and not ck:
        cfg["seed"] = a.seed
    if a.time_padding and a.time_padding != cfg.get("time_padding", "zeros"):
        if rank == 0:
            print(f"time padding {cfg.get('time_padding', 'zeros')} -> {a.time_padding} (issue-9 ablation; the "
                  "weights carry over, the checkpoint records the change)", file=sys.stderr)
        cfg["time_padding"] = a.time_padding
    if cfg["batch"] % world:
        raise SystemExit(f"batch {cfg['batch']} does not split evenly over {world} ranks")
    from . import dataset as ds
    if rank == 0:  # rank 0 builds the cache if it is missing; the others wait for it
        try:
            ds.load(Path(a.data))
        except FileNotFoundError:
            data_dir = ds.resolve_data_dir(a.data_dir)
            ds.build(data_dir, Path(a.data) if not str(a.data).endswith(".npz") else Path(a.data).parent)
    if world > 1:
        dist.barrier()
    data = ds.load(Path(a.data))
    tr = Trainer(cfg, data, device, rank, world)
    if ck:
        tr.load_state_dict(ck, a.ema_model)
        if rank == 0:
            print(f"resumed {ckpt} at step {tr.step_i}", file=sys.stderr)
    tr.reseed_rank()
    log_dir = Path(a.log_dir) if a.log_dir else ckpt.parent
    log_dir.mkdir(parents=True, exist_ok=True)
    png = Path(a.plot) if a.plot else log_dir / "loss.png"
    stop_t = parse_stop_at(a.stop_at)
    hw = hardware_string(device) + (f", {world} DDP ranks" if world > 1 else "")
    # a resumed run keeps every distinct setup it ran on
    tr.hardware = tr.hardware_prev if hw in tr.hardware_prev.split("; ") else "; ".join(
        x for x in (tr.hardware_prev, hw) if x)
    stop = {"flag": False}

    def on_signal(signum, frame):  # finish the current step, then save and exit
        stop["flag"] = True

    if a.benchmark:
        benchmark(tr, a.benchmark, hw)
        if world > 1:
            dist.destroy_process_group()
        return
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if rank == 0:
        print(f"config {json.dumps(cfg)}; {len(data['train'])} training clips; {hw}", file=sys.stderr)
    last_ck = time.time()
    t_prev = time.time()
    n_since, t_rate = 0, time.time()

    def save_all():
        if rank == 0:
            tr.save(ckpt)
            write_log(tr.history, log_dir / "train_log.csv", png)

    def agree(*flags: bool) -> list[bool]:  # MAX over the ranks: all stop / save at the same step
        if world == 1:
            return list(flags)
        t = torch.tensor([int(f) for f in flags], dtype=torch.int32, device=tr.device)
        dist.all_reduce(t, op=dist.ReduceOp.MAX)
        return [bool(v) for v in t.tolist()]

    while True:
        want_stop = (stop["flag"] or (a.iters is not None and tr.step_i >= a.iters)
                     or (stop_t is not None and time.time() >= stop_t))
        want_stop, want_save = agree(want_stop, time.time() - last_ck > a.ckpt_minutes * 60)
        if want_stop:
            break
        if want_save:
            save_all()
            last_ck = t_prev = time.time()
        log = tr.reduce_log(tr.step())
        now = time.time()
        tr.wall += now - t_prev
        t_prev = now
        log["time_s"] = round(tr.wall, 2)
        if rank == 0:
            tr.history.append(log)
        n_since += 1
        if tr.step_i % 100 == 0 and rank == 0:
            rate = n_since / (now - t_rate)
            n_since, t_rate = 0, now
            print(f"step {tr.step_i} {rate:.2f} it/s d {log['d']:.3f} g {log['g']:.3f} "
                  f"fc {log['foot_contact']:.3f} enc {log['encourage']:.3f}", file=sys.stderr, flush=True)
    save_all()
    if rank == 0:
        print(f"saved {ckpt} at step {tr.step_i} (wall {tr.wall:.0f}s)", file=sys.stderr)
    if a.export and rank == 0:
        full = tr.state_dict()
        export(full, Path(a.export))
        print(f"exported {a.export}", file=sys.stderr)
        if a.slim_ckpt:
            write_slim(full, a.export, Path(a.slim_ckpt))
            print(f"wrote compact checkpoint {a.slim_ckpt}", file=sys.stderr)
    if world > 1:
        dist.barrier()
        dist.destroy_process_group()


if __name__ == "__main__":
    main()
