#!/usr/bin/env bash
# The HDF5 ingest benchmark: grifdata's LIBERO ingest beside the Python converter
# (bench/hdf5_peer.py: h5py, Pillow, pyarrow, 2 processes), at 1x (10 demos, 1,200 frames of
# two 128x128 cameras) and 5x (50 demos): wall time, frames/s, the ratio and peak RSS.
# `ratio` uses the peer's own clock (from after its imports); `process_ratio` the peer
# process's wall time, measured as grifdata's is.
# Run only on an idle machine (uptime load < 1.5), with a release build:
#   cargo build --release -p grifdata
#   bench/hdf5_bench.sh [GRIFDATA_BINARY] [PYTHON]
# PYTHON needs h5py, numpy, Pillow and pyarrow (tests/interop/hdf5-requirements.txt plus
# pyarrow from bench/requirements.txt). Input and output go to a temporary folder.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
bin="${1:-$here/../target/release/grifdata}"
py="${2:-python3}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
for scale in 1 5; do
  demos=$((10 * scale))
  "$py" "$here/hdf5_make_input.py" "$demos" "$work/in$scale.hdf5"
  size=$(du -m "$work/in$scale.hdf5" | cut -f1)
  /usr/bin/time -f "%e %M" -o "$work/g.time" "$bin" ingest "$work/in$scale.hdf5" \
    --out "$work/g$scale" --fps 20 --jobs 2 --image-size 128 >/dev/null 2>&1
  read -r gsecs grss < "$work/g.time"
  # The peer's own clock starts after its imports and its listing of the demos; the
  # process's wall time (what a user waits for, as grifdata's is) is measured as well.
  peer=$(/usr/bin/time -f "%e" -o "$work/p.time" "$py" "$here/hdf5_peer.py" "$work/p$scale" 2 "$work/in$scale.hdf5")
  read -r pwall < "$work/p.time"
  psecs=$(sed -E 's/.*peer_secs=([0-9.]+).*/\1/' <<<"$peer")
  prss=$(sed -E 's/.*peer_peak_rss_MB=([0-9.]+).*/\1/' <<<"$peer")
  frames=$((demos * 120))
  echo "scale=${scale}x input=${size}MB frames=$frames grifdata_secs=$gsecs grifdata_peak_rss_MB=$((grss / 1024)) peer_secs=$psecs peer_peak_rss_MB=$prss ratio=$(echo "$psecs / $gsecs" | bc -l | cut -c1-4) peer_process_secs=$pwall process_ratio=$(echo "$pwall / $gsecs" | bc -l | cut -c1-4)"
  rm -rf "$work/g$scale" "$work/p$scale" "$work/in$scale.hdf5"
done
