"""Benchmark of the PyTorch generators on CPU, for `modi bench`.

`--impl official-fast`: `reference.OfficialGenerator(fast=True)`, the official `--conv3fast` path
(SkeletonAwareFastConvTraits: grouped conv2d over the dense masked weights), the official code's fastest CPU path;
`--impl official`: `reference.OfficialGenerator`, the official `--conv3` path (grouped conv3d, same weights);
`--impl gathered`: the trainer's `nets.Generator`, the same math over the sparse neighbour edges;
`--impl encoder`: `reference.OfficialEncoder` (the official `Discriminator` as `train_encoder.py` builds it, dense
masked weights) on normalised motions `(B, 4, 23, 64)`, predictor width `--hidden`.
Prints one line per batch size: `batch B ms_per_call motions_per_s`. Usage:
`python3 python/modi_py/bench_reference.py --impl official --channels 256,128,64,64,32 --batches 1,16,256 --seconds 3`.
Uses all torch threads of the machine (torch default) and float32, no autograd.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import torch  # noqa: E402

from modi_py.hierarchy import JASPER_FEET, JASPER_PARENTS  # noqa: E402
from modi_py.reference import OFFICIAL_FRAMES, OfficialGenerator  # noqa: E402


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--channels", default="256,128,64,64,32")
    ap.add_argument("--batches", default="1,16,256")
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--impl", choices=["official-fast", "official", "gathered", "encoder"], default="official")
    ap.add_argument("--hidden", type=int, default=7168, help="encoder predictor width (official 7168)")
    a = ap.parse_args(argv)
    channels = [int(c) for c in a.channels.split(",")]
    torch.manual_seed(0)
    if a.impl == "encoder":
        from modi_py.reference import OfficialEncoder
        g = OfficialEncoder(JASPER_PARENTS, JASPER_FEET, channels, OFFICIAL_FRAMES, hidden=a.hidden).eval()
    elif a.impl in ("official", "official-fast"):
        g = OfficialGenerator(JASPER_PARENTS, JASPER_FEET, channels, OFFICIAL_FRAMES,
                              fast=a.impl == "official-fast").eval()
    else:
        from modi_py.hierarchy import build_hierarchy
        from modi_py.nets import Generator
        g = Generator(build_hierarchy(JASPER_PARENTS, JASPER_FEET), channels, OFFICIAL_FRAMES).eval()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"CPU capability {torch.backends.cpu.get_cpu_capability()}", flush=True)
    for b in (int(x) for x in a.batches.split(",")):
        if a.impl == "encoder":
            x = torch.randn(b, 4, g.levels[-1].entities, OFFICIAL_FRAMES[-1])
            run = lambda: g(x)  # noqa: E731
        else:
            z = torch.randn(b, 512)
            run = lambda: g([z])  # noqa: E731
        with torch.no_grad():
            run()
            calls, start = 0, time.perf_counter()
            while calls == 0 or time.perf_counter() - start < a.seconds:
                run()
                calls += 1
        per = (time.perf_counter() - start) / calls
        print(f"batch {b} {per * 1e3:.3f} {b / per:.3f}", flush=True)


if __name__ == "__main__":
    main()
