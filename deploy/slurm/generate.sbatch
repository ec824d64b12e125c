#!/bin/bash
# One shard of a seed range per array task (docs/scaling.md). Submit with the merge as a dependent job:
#
#   jid=$(sbatch --parsable deploy/slurm/generate.sbatch)
#   sbatch --dependency=afterok:$jid deploy/slurm/merge.sbatch
#
# Every task runs the same command; `--shard I/N` picks its slice of --seeds (cut on 256-seed blocks) and inserts
# it into the file names (parts/gen.<first>-<end>.npy, .w.npy, .seeds.json), so the tasks never collide. A task
# that fails can be rerun alone (sbatch --array=<I> ...): its outputs are written all or nothing.
# crates/modi-cli/tests/cli_shard.rs runs this file's command for every task locally and checks the merge.
#SBATCH --job-name=modi-generate
#SBATCH --array=0-7
#SBATCH --cpus-per-task=8
#SBATCH --mem=2G
#SBATCH --time=02:00:00
#SBATCH --output=logs/modi-generate-%A_%a.out
set -euo pipefail
mkdir -p parts
modi generate --seeds 0..1000000 --shard "$SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT" --backend cpu --out parts/gen.npy
