#!/usr/bin/env bash
# The RLDS ingest benchmark: `grifdata ingest` of a TFDS folder in the BridgeData V2 RLDS
# layout beside the Python converter a user would otherwise write (bench/rlds_peer.py:
# tfrecord, Pillow, pyarrow, JOBS processes), on the same input in the same run, at 1x and
# 5x the frames; prints each side's frames/s and peak RSS and the ratio.
#
#   GRIFDATA_PYTHON=/tmp/rlds-venv/bin/python bench/rlds_bench.sh   # FRAMES=3000 SHARDS=8 JOBS=2
#
# The Python needs tests/interop/rlds-requirements.txt plus pyarrow. Run it on an idle
# machine (uptime load below 1.5): the release build and both sides use every core given.
set -euo pipefail
FRAMES=${FRAMES:-3000}
SHARDS=${SHARDS:-8}
JOBS=${JOBS:-2}
PY=${GRIFDATA_PYTHON:-/tmp/rlds-venv/bin/python}
ROOT=$(cd "$(dirname "$0")/.." && pwd)
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
cd "$ROOT"
cargo build --release --locked -p grifdata --bin grifdata
# A copy: a shared target dir's binary can be replaced by another build mid-run.
BIN="$WORK/grifdata"
cp "${CARGO_TARGET_DIR:-$ROOT/target}/release/grifdata" "$BIN"
echo "| scale | frames | grifdata frames/s | grifdata peak RSS MB | peer frames/s | peer peak RSS MB | ratio | ratio, peer process wall |"
echo "|---:|---:|---:|---:|---:|---:|---:|---:|"
for scale in 1 5; do
  n=$((FRAMES * scale))
  s=$((SHARDS * scale))
  "$PY" bench/make_rlds_bench.py "$WORK/in$scale" "$n" "$s" 2>/dev/null
  dir="$WORK/in$scale/bridge_dataset/1.0.0"
  /usr/bin/time -f "%e %M" -o "$WORK/g.time" \
    "$BIN" ingest "$dir" --out "$WORK/g$scale" --jobs "$JOBS" --image-size 128 --fps 5 >/dev/null 2>&1
  read -r gsecs grss < "$WORK/g.time"
  # The peer's own clock starts after its imports; its process's wall time (measured as
  # grifdata's is) gives the second ratio.
  peer=$(/usr/bin/time -f "%e" -o "$WORK/p.time" "$PY" bench/rlds_peer.py "$WORK/p$scale" "$JOBS" "$dir"/*-train.tfrecord-*)
  read -r pwall < "$WORK/p.time"
  pframes=$(sed -n 's/.*peer_frames=\([0-9]*\).*/\1/p' <<< "$peer")
  pfps=$(sed -n 's/.*peer_frames_per_sec=\([0-9.]*\).*/\1/p' <<< "$peer")
  prss=$(sed -n 's/.*peer_peak_rss_MB=\([0-9]*\).*/\1/p' <<< "$peer")
  gfps=$(awk -v f="$pframes" -v s="$gsecs" 'BEGIN { printf "%.1f", f / s }')
  ratio=$(awk -v g="$gfps" -v p="$pfps" 'BEGIN { printf "%.2f", g / p }')
  pratio=$(awk -v g="$gsecs" -v p="$pwall" 'BEGIN { printf "%.2f", p / g }')
  echo "| ${scale}x | $pframes | $gfps | $((grss / 1024)) | $pfps | $prss | $ratio | $pratio |"
  rm -rf "$WORK/in$scale" "$WORK/g$scale" "$WORK/p$scale"
done
