#!/bin/sh
# Sharded ingest on one machine: N shards as N processes (xargs -P), then one merge.
#
#   deploy/local-xargs.sh SOURCE_DIR OUT_DIR [SHARDS] [JOBS_PER_SHARD]
#
# Needs only a local disk. A failed shard: rerun `grifdata ingest ... --shard I/N` for that
# index (it redoes only its shard), then the merge line.
set -eu
SOURCES=${1:?usage: local-xargs.sh SOURCE_DIR OUT_DIR [SHARDS] [JOBS_PER_SHARD]}
OUT=${2:?usage: local-xargs.sh SOURCE_DIR OUT_DIR [SHARDS] [JOBS_PER_SHARD]}
N=${3:-4}
JOBS=${4:-1}
mkdir -p "$OUT/shards"
seq 0 $((N - 1)) | xargs -P "$N" -I{} sh -c \
  "grifdata ingest '$SOURCES' --out '$OUT/shards/shard-{}' --shard {}/$N --jobs $JOBS || [ \$? -eq 3 ]"
grifdata merge "$OUT"/shards/shard-* --out "$OUT/dataset"
