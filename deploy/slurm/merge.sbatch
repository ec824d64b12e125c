#!/bin/bash
# Merge the shards of deploy/slurm/generate.sbatch once every array task succeeded (submit it with
# --dependency=afterok:<array job id>). Refuses (exit 2) a missing, overlapping or foreign shard, naming it.
#SBATCH --job-name=modi-merge
#SBATCH --cpus-per-task=1
#SBATCH --mem=512M
#SBATCH --time=01:00:00
#SBATCH --output=logs/modi-merge-%j.out
set -euo pipefail
mkdir -p merged
modi merge --out merged/gen.npy parts/
