#!/bin/bash
# Sharded ingest on SLURM: one array task per shard, then one merge.
#
#   sbatch --array=0-15 deploy/slurm-ingest.sbatch /shared/raw /shared/out
#   sbatch --dependency=afterok:<ARRAY_JOB_ID> --wrap \
#     "grifdata merge /shared/out/shards/shard-* --out /shared/out/dataset"
#
# Needs: a filesystem every node sees (the sources and the output), and grifdata on PATH.
# Size the array first: `grifdata ingest --plan-shards 16 /shared/raw` prints sources and
# bytes per shard. Each task finds the same sources and keeps its share (a stable hash of
# each source's path below the SOURCE argument), so no coordination is needed.
# A failed task: rerun that index (sbatch --array=7 ...); it redoes only its shard (sources
# already in the shard are skipped). Then run the merge. Keep the SOURCE arguments and
# options the same in every task: the shards of one run share a run id, and the merge puts
# their episodes back into the order one unsharded ingest would write.
#SBATCH --job-name=grifdata-ingest
#SBATCH --cpus-per-task=8
#SBATCH --mem=8G
#SBATCH --time=04:00:00
set -euo pipefail
SOURCES=${1:?usage: sbatch --array=0-N slurm-ingest.sbatch SOURCE_DIR OUT_DIR}
OUT=${2:?usage: sbatch --array=0-N slurm-ingest.sbatch SOURCE_DIR OUT_DIR}
mkdir -p "$OUT/shards"
# --shard auto reads SLURM_ARRAY_TASK_ID, SLURM_ARRAY_TASK_MIN and SLURM_ARRAY_TASK_COUNT.
# Exit 3 means some episodes were skipped (listed in the log); the shard is still written.
grifdata ingest "$SOURCES" \
  --out "$OUT/shards/shard-$(printf %05d "$SLURM_ARRAY_TASK_ID")" \
  --shard auto --jobs "${SLURM_CPUS_PER_TASK:-8}" --image-size 128 || [ $? -eq 3 ]
