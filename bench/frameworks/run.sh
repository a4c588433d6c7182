#!/usr/bin/env bash
# Times one grif-small step in candle (2 threads and 1), after building it in release mode.
# Compare with: cargo bench -p grifdata-train --bench step (grifdata and PyTorch, same run).
set -euo pipefail
cd "$(dirname "$0")"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-../../target/frameworks}"
cargo build --release --locked --bin candle_step
for threads in 2 1; do
  RAYON_NUM_THREADS=$threads "$CARGO_TARGET_DIR/release/candle_step" "$threads"
done
