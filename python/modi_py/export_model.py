"""Export the G_ema of a trainer checkpoint to our model format (docs/MODEL_FORMAT.md).

`python3 -m modi_py.export_model --ckpt training/checkpoint.pt --out assets/default.modi.safetensors`
`--slim-ckpt training/checkpoint.pt` also writes the compact checkpoint (`train.slim_checkpoint`: no G_ema, which is
rebuilt from the model on resume; 8-bit Adam second moments; the loss history in `train_log.csv` beside it).
The file is written atomically (temp file + rename) by `model_format.write_model`, with provenance (training data,
licence CC BY-NC 4.0 with attribution, iterations, wall time, hardware, config) in the metadata.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from .train import export, load_checkpoint


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ckpt", default="training/checkpoint.pt")
    ap.add_argument("--out", required=True)
    ap.add_argument("--name", default="bandai-small")
    ap.add_argument("--notes", default=None, help="provenance notes (default: see assets/README.md)")
    ap.add_argument("--slim-ckpt", default=None,
                    help="also write the compact copy of --ckpt here (no G_ema: resuming rebuilds it from --out; "
                         "8-bit Adam moments; train_log.csv beside it)")
    a = ap.parse_args(argv)
    ck = load_checkpoint(Path(a.ckpt))
    extra = {"notes": a.notes} if a.notes else None
    export(ck, Path(a.out), a.name, extra)
    if a.slim_ckpt:
        from .train import write_slim
        write_slim(ck, a.out, Path(a.slim_ckpt))
    from .model_format import read_model
    _, meta = read_model(a.out)
    print(json.dumps({"out": a.out, "iterations": meta["provenance"]["iterations"],
                      "channels": [lv["channels"] for lv in meta["levels"]]}))


if __name__ == "__main__":
    main()
