"""Data-parallel training (DistributedDataParallel over gloo, the CPU setup `torchrun` uses) against the one-process
trainer.

Oracles:
- gradients: two ranks with half of a fixed batch each produce, after DDP's averaging, the gradient of the whole batch
  computed by one process (Adam with beta1 = 0 stores exactly the last gradient in exp_avg). D's minibatch-stddev
  groups samples i, i + B/4, ...: the one-process batch interleaves the two halves so that its two groups are
  exactly the ranks' groups;
- replica consistency: after steps with R1 and path-length regularisation, both ranks hold bit-identical G, D, G_ema
  and optimiser states;
- the CLI under `torch.distributed.run`: trains, stops at the asked iteration, resumes, exports a model that
  `check_model` accepts, and writes a compact checkpoint that a one-process run resumes from.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from modi_py import model_format as mf
from modi_py.train import Trainer, load_checkpoint
from test_train import synthetic_data, tiny_config

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _fixed_inputs(batch: int):
    """A fixed global real batch and the z of the D and G steps (no mixing), all (batch, ...)."""
    g = torch.Generator().manual_seed(123)
    data = synthetic_data(12)
    real = torch.as_tensor(data["train"][torch.randint(12, (batch,), generator=g).numpy()])
    zs = [torch.randn(batch, 512, generator=g) for _ in range(2)]
    return data, real, zs


def _one_step_grads(tr: Trainer, real: torch.Tensor, zs: list[torch.Tensor]) -> dict:
    """Run iteration 1 (no R1, no path length) on this rank's slices of the fixed inputs; return the gradients
    (exp_avg: beta1 = 0) of D's and G's parameters."""
    b = tr.local_batch
    sl = slice(tr.rank * b, (tr.rank + 1) * b)
    if tr.world == 1:  # rank halves interleaved: the stddev groups {0, 2, 4, 6}, {1, 3, 5, 7} are the halves
        order = torch.arange(real.shape[0]).view(2, -1).t().flatten()
        real, zs = real[order], [z[order] for z in zs]
    calls = iter(zs)
    tr.real_batch = lambda: real[sl].clone()
    tr.noise = lambda batch: [next(calls)[sl]]
    tr.step_i = 1
    tr.step()
    return {name: [opt.state[p]["exp_avg"].clone() for p in group]
            for name, opt, group in (("D", tr.d_optim, tr.D.parameters()), ("G", tr.g_optim, tr.G.parameters()))}


def _worker(rank: int, world: int, init: str, out_dir: str, mode: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=world)
    try:
        if mode == "grads":
            data, real, zs = _fixed_inputs(8)
            tr = Trainer(tiny_config(8), data, rank=rank, world=world)
            res = _one_step_grads(tr, real, zs)
        else:  # "replicas": ordinary steps 0..5 (R1 at 0, path length at 0 and 4), own noise per rank
            tr = Trainer(tiny_config(8), synthetic_data(12), rank=rank, world=world)
            tr.reseed_rank()
            logs = [tr.reduce_log(tr.step()) for _ in range(6)]
            res = {"logs": logs, "G": tr.G.state_dict(), "D": tr.D.state_dict(), "G_ema": tr.G_ema.state_dict(),
                   "g_optim": tr.g_optim.state_dict(), "d_optim": tr.d_optim.state_dict(),
                   "pl_mean": tr.pl_mean.clone()}
        torch.save(res, os.path.join(out_dir, f"{mode}{rank}.pt"))
    finally:
        dist.destroy_process_group()


def _run_ranks(tmp_path, mode: str, world: int = 2) -> list[dict]:
    init = f"file://{tmp_path}/rendezvous-{mode}"
    mp.spawn(_worker, args=(world, init, str(tmp_path), mode), nprocs=world, join=True)
    return [torch.load(tmp_path / f"{mode}{r}.pt", weights_only=False) for r in range(world)]


def test_ddp_gradient_equals_whole_batch_gradient(tmp_path):
    torch.set_num_threads(1)
    ranks = _run_ranks(tmp_path, "grads")
    data, real, zs = _fixed_inputs(8)
    single = _one_step_grads(Trainer(tiny_config(8), data), real, zs)
    for net in ("D", "G"):
        scale = max(g.abs().max().item() for g in single[net])
        err = max((a - b).abs().max().item() for a, b in zip(ranks[0][net], single[net]))
        print(f"{net}: max |grad(2 ranks) - grad(1 process)| = {err:.3g} on max |grad| {scale:.3g}")
        assert scale > 0
        assert err <= 2e-5 * scale, (net, err, scale)
        for a, b in zip(ranks[0][net], ranks[1][net]):
            assert torch.equal(a, b)  # every rank applies the same averaged gradient


def test_ddp_ranks_stay_identical_through_regularisation(tmp_path):
    r0, r1 = _run_ranks(tmp_path, "replicas")
    assert "r1" in r0["logs"][0] and "path" in r0["logs"][4]
    assert r0["logs"] == r1["logs"]  # reduced losses agree
    for key in ("G", "D", "G_ema"):
        for (n, a), b in zip(r0[key].items(), r1[key].values()):
            assert torch.equal(a, b), (key, n)
    for key in ("g_optim", "d_optim"):
        for k, st in r0[key]["state"].items():
            assert torch.equal(st["exp_avg_sq"], r1[key]["state"][k]["exp_avg_sq"]), (key, k)
    assert torch.equal(r0["pl_mean"], r1["pl_mean"])


def _write_cache(path, data: dict) -> None:
    """A dataset cache in the layout of modi_py.dataset.build / load."""
    np.savez(path, train=data["train"], heldout=data["train"][:4], mean=data["mean"], std=data["std"],
             offsets=data["offsets"], parents=np.array(data["parents"]), names=np.array(data["names"]),
             fps=np.array(30.0), stats=np.array(json.dumps({"synthetic": True})))


def _cli(args: list[str], nproc: int = 1) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.path.join(REPO, "python"), OMP_NUM_THREADS="1")
    pre = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={nproc}"] if nproc > 1 \
        else [sys.executable]
    r = subprocess.run(pre + ["-m", "modi_py.train", *args], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-4000:]
    return r


def test_torchrun_trains_resumes_and_exports(tmp_path):
    _write_cache(tmp_path / "data.npz", synthetic_data(12))
    common = ["--data", str(tmp_path / "data.npz"), "--ckpt", str(tmp_path / "ck.pt"), "--log-dir", str(tmp_path),
              "--threads", "1"]
    _cli(common + ["--fresh", "--channels", "16,8,8,8,8", "--batch", "4", "--iters", "5"], nproc=2)
    assert load_checkpoint(tmp_path / "ck.pt")["step"] == 5
    model, slim = tmp_path / "m.modi.safetensors", tmp_path / "slim" / "checkpoint.pt"
    _cli(common + ["--iters", "9", "--export", str(model), "--slim-ckpt", str(slim)], nproc=2)
    ck = load_checkpoint(tmp_path / "ck.pt")
    assert ck["step"] == 9 and [h["step"] for h in ck["history"]] == list(range(9))
    assert "2 DDP ranks" in ck["hardware"]
    tensors, meta = mf.read_model(str(model))
    assert mf.check_model(tensors, meta) == []
    assert meta["provenance"]["iterations"] == 9
    # the compact checkpoint (no G_ema, 8-bit moments, history in the CSV beside it) resumes in one process
    compact = load_checkpoint(slim)
    assert "G_ema" not in compact and "history" not in compact
    assert (slim.parent / "train_log.csv").is_file()
    _cli(["--data", str(tmp_path / "data.npz"), "--ckpt", str(slim), "--log-dir", str(tmp_path / "one"),
          "--threads", "1", "--iters", "10"])
    again = load_checkpoint(slim)
    assert again["step"] == 10 and [h["step"] for h in again["history"]] == list(range(10))
    assert again["history"][:9] == ck["history"]
