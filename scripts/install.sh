#!/usr/bin/env bash
# Sets up everything bagbc needs, only what is missing: system packages (Vulkan driver), a
# virtual environment in .venv, torch (the CPU wheel where there is no GPU), and bagbc itself.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}

scripts/system-deps.sh

if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -m venv "$VENV"
  "$VENV/bin/pip" install -q --upgrade pip 2>&1 | grep -v "is ignored" || true
fi
pip_q() { "$VENV/bin/pip" install -q "$@" 2>&1 | grep -v "is ignored: it is neither" || true; }

if ! "$VENV/bin/python" -c "import torch" 2>/dev/null; then
  # the same torch on every machine (pyproject pins the range): the package index gives the CUDA
  # build on a GPU machine's platform and the CPU build (2.13.0+cpu) where it serves one
  pip_q "torch==2.13.0"
fi
pip_q -e ".[test${BAGBC_EXTRAS:+,$BAGBC_EXTRAS}]"
"$VENV/bin/python" -c "import bagbc, torch, mani_skill, mplib, numpy; assert numpy.__version__ < '2', numpy.__version__" \
  || { echo "install: the environment is incomplete (see the messages above)" >&2; exit 1; }
