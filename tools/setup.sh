#!/usr/bin/env bash
# Create .venv in the repository root and install rvop-dist with its test extras.
# torch is installed first as exactly torch==2.13.0 (a CPU wheel); any other torch request
# would download a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet "torch==2.13.0"
.venv/bin/python -m pip install --quiet -e ".[dev]"
