#!/usr/bin/env bash
# The framework choice, measured in one run: one grif-small training step (batch 256,
# forward + backward + AdamW) in candle and burn (release builds, 2 threads then 1), then
# grifdata's trainer and the PyTorch twin (cargo bench -p grifdata-train --bench step).
# Building burn takes about 10 minutes on 2 cores the first time.
set -euo pipefail
cd "$(dirname "$0")"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-../../target/frameworks}"
cargo build --release --locked --bin candle_step --bin burn_step
for threads in 2 1; do
  RAYON_NUM_THREADS=$threads "$CARGO_TARGET_DIR/release/candle_step" "$threads"
  RAYON_NUM_THREADS=$threads "$CARGO_TARGET_DIR/release/burn_step" "$threads"
done
cd ../..
unset CARGO_TARGET_DIR
GRIFDATA_BENCH_ROUNDS="${GRIFDATA_BENCH_ROUNDS:-3}" cargo bench -p grifdata-train --bench step 2>&1 | grep -v '^ *\(Compiling\|Finished\|Running\)'
