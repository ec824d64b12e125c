"""modi_py: the Python side of the MoDi port.

Reference modules (owned by the reference side): `hierarchy` (skeleton pooling, §1.4-1.5), `rng` (project latent
RNG), `model_format` (our safetensors model format and a torch forward on it), `reference` (the official generator
re-implemented with the official dense masked weights), `official_ckpt` (official-format test checkpoints),
`import_official` (self-contained official-checkpoint importer), `make_goldens` (golden files for the Rust side).
Training modules (bvh, dataset, nets, train, ...) live beside them. Import submodules explicitly; this package
imports nothing heavy on its own.
"""
