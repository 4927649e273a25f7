#!/usr/bin/env bash
# Idempotent set-up: a virtual environment in .venv with every dependency of every suite.
# torch is installed first and pinned, so a CPU machine takes its CPU wheel (not a CUDA build).
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$python" -m venv .venv
fi
.venv/bin/python -m pip install -q --disable-pip-version-check "torch==2.13.0"
.venv/bin/python -m pip install -q --disable-pip-version-check -e ".[all]"
