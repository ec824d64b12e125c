"""Export the G_ema of a trainer checkpoint to our model format (docs/MODEL_FORMAT.md).

`python3 -m modi_py.export_model --ckpt training/checkpoint.pt --out assets/default.modi.safetensors`
`--slim-ckpt training/checkpoint.pt` also writes the compact checkpoint (`train.slim_checkpoint`: no G_ema, which is
rebuilt from the model on resume; 8-bit Adam second moments; the loss history in `train_log.csv` beside it).
`--discriminator` also writes the checkpoint's D (built exactly as the trainer builds it, loaded from ck['D'], not
an EMA) as the discriminator section (MODEL_FORMAT.md §7, version 3); `--encoder-from M.safetensors` copies the
encoder section (tensors and metadata, §6) of an existing model file, so that G + E + D can be assembled in one
file. Without these flags the output is the generator-only file (version 1), as before. A checkpoint trained with
`--time-padding replicate` (the issue-9 ablation) exports with the metadata key `"time_padding": "replicate"`, and
then every file it gives is version 4 (MODEL_FORMAT.md); a generator file taken for a compact checkpoint must have
the checkpoint's time padding.
A compact checkpoint (the committed `training/checkpoint.pt`) has no G_ema: with `--discriminator` / `--encoder-from`
the generator is then taken from `--generator-from M.safetensors` (default: the model the checkpoint names, i.e.
`assets/default.modi.safetensors`), which must have been exported at the checkpoint's iteration. So the default model
with its discriminator is
`python3 -m modi_py.export_model --ckpt training/checkpoint.pt --discriminator --encoder-from assets/default.modi.safetensors --out M.safetensors`.
The file is written atomically (temp file + rename) by `model_format.write_model`, with provenance (training data,
licence CC BY-NC 4.0 with attribution, iterations, wall time, hardware, config) in the metadata.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from .train import export, load_checkpoint


def encoder_section(path: str) -> tuple:
    """(encoder tensors, encoder metadata object) of the model file `path`; SystemExit when it has none."""
    from .model_format import ModelFormatError, read_model
    try:
        tensors, meta = read_model(path)
    except (OSError, ModelFormatError) as e:
        raise SystemExit(f"--encoder-from {path}: {e}")
    if meta.get("encoder") is None:
        raise SystemExit(f"--encoder-from {path}: the file has no encoder section (metadata 'encoder')")
    return {k: v for k, v in tensors.items() if k.startswith("encoder.")}, meta["encoder"]


def generator_section(ck: dict, name: str, extra: dict | None, generator_from: str | None) -> tuple:
    """(generator tensors, generator-only meta: version 1, or 4 with replicate time padding) of a checkpoint: its
    G_ema, or for a compact checkpoint (no G_ema) the generator of `generator_from` (default: the model file the
    checkpoint names), which must have been exported at the checkpoint's step and with its time padding.
    SystemExit naming the file otherwise."""
    from . import model_format as mf
    from .train import check_model_padding, export_generator
    if "G_ema" in ck:
        tensors, meta = export_generator(ck, name, extra)
        return {k: v.numpy() for k, v in tensors.items()}, meta
    path = generator_from or ck.get("g_ema_model")
    if not path:
        raise SystemExit("the checkpoint is compact (no G_ema): give --generator-from M.safetensors exported at its step")
    try:
        tensors, meta = mf.read_model(str(path))
    except (OSError, mf.ModelFormatError) as e:
        raise SystemExit(f"--generator-from {path}: {e}")
    it = meta.get("provenance", {}).get("iterations")
    if it is None or int(it) != int(ck["step"]):
        raise SystemExit(f"--generator-from {path}: exported at iteration {it}, the compact checkpoint is at step "
                         f"{ck['step']} (its G_ema is that file's generator only when they agree)")
    try:
        check_model_padding(ck, meta, f"--generator-from {path}")
    except ValueError as e:
        raise SystemExit(str(e))
    meta = {k: v for k, v in meta.items() if k not in ("encoder", "discriminator")}
    meta["version"] = mf.content_version(meta)  # 1, or 4 with time_padding
    return {k: v for k, v in tensors.items() if not k.startswith(("encoder.", "discriminator."))}, meta


def build_model(ck: dict, name: str, extra: dict | None, discriminator: bool = False,
                encoder_from: str | None = None, notes: str | None = None, generator_from: str | None = None) -> tuple:
    """(tensors name -> float32 array, meta) of the file to write: G_ema of the checkpoint (`generator_section`),
    plus the encoder section of `encoder_from` and the checkpoint's D when asked (each checked by `model_format`)."""
    from . import model_format as mf
    from .train import checkpoint_discriminator
    tensors, meta = generator_section(ck, name, extra, generator_from)
    if encoder_from:
        enc_t, enc_meta = encoder_section(encoder_from)
        try:
            tensors, meta = mf.with_encoder(tensors, meta, enc_t, enc_meta)
        except mf.ModelFormatError as e:
            raise SystemExit(f"--encoder-from {encoder_from}: its encoder does not fit this generator ({e})")
    if discriminator:
        D = checkpoint_discriminator(ck)
        d_t = {k: v.numpy() for k, v in D.export_tensors().items()}
        it = int(ck["step"])
        training = {"iterations": it,
                    "notes": notes or f"modi_py.train discriminator D (not an EMA) at iteration {it}, trained "
                                      "against G; exported by modi_py.export_model --discriminator"}
        tensors, meta = mf.with_discriminator(tensors, meta, d_t, D.meta_section(training))
    return tensors, meta


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ckpt", default="training/checkpoint.pt")
    ap.add_argument("--out", required=True)
    ap.add_argument("--name", default="bandai-small")
    ap.add_argument("--notes", default=None, help="provenance notes (default: see assets/README.md)")
    ap.add_argument("--slim-ckpt", default=None,
                    help="also write the compact copy of --ckpt here (no G_ema: resuming rebuilds it from --out; "
                         "8-bit Adam moments; train_log.csv beside it)")
    ap.add_argument("--discriminator", action="store_true",
                    help="also write the checkpoint's D as the discriminator section (MODEL_FORMAT.md §7, v3)")
    ap.add_argument("--encoder-from", default=None, metavar="M.safetensors",
                    help="copy the encoder section (tensors + metadata) of this model file into the output")
    ap.add_argument("--discriminator-notes", default=None, help="notes of the discriminator section's training info")
    ap.add_argument("--generator-from", default=None, metavar="M.safetensors",
                    help="for a compact checkpoint (no G_ema): the model file exported at its step whose generator "
                         "to use (default: the one the checkpoint names)")
    a = ap.parse_args(argv)
    ck = load_checkpoint(Path(a.ckpt))
    extra = {"notes": a.notes} if a.notes else None
    if a.discriminator or a.encoder_from:
        from .model_format import write_model
        tensors, meta = build_model(ck, a.name, extra, a.discriminator, a.encoder_from, a.discriminator_notes,
                                    a.generator_from)
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        write_model(a.out, tensors, meta)
    else:
        export(ck, Path(a.out), a.name, extra)
    if a.slim_ckpt:
        from .train import write_slim
        write_slim(ck, a.out, Path(a.slim_ckpt))
    from .model_format import read_model
    _, meta = read_model(a.out)
    info = {"out": a.out, "iterations": meta["provenance"]["iterations"],
            "channels": [lv["channels"] for lv in meta["levels"]]}
    if a.discriminator or a.encoder_from:
        info.update(version=meta["version"], encoder=meta.get("encoder") is not None,
                    discriminator=meta.get("discriminator") is not None)
    print(json.dumps(info))


if __name__ == "__main__":
    main()
