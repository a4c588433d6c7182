#!/usr/bin/env bash
# Installs the PyTorch peer of the trainer benchmark into target/tmp/torch-venv (about 3 GB:
# PyPI's Linux torch wheel pulls the CUDA runtime even for CPU use). Not needed by the tests.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv target/tmp/torch-venv
target/tmp/torch-venv/bin/pip install -q -r bench/torch-requirements.txt
