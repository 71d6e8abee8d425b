#!/usr/bin/env bash
# Create .venv (once) and install the package with its ROS 2 (PyPI wheels), plot, test and fast (numba)
# extras. The test run hides numba but for the compiled path's own tests (test/conftest.py).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
fi
stamp=.venv/.installed-$(cat setup.py scripts/bootstrap.sh | sha1sum | cut -c1-12)
if [ ! -f "$stamp" ]; then
    .venv/bin/python -m pip install -q --upgrade pip
    .venv/bin/python -m pip install -q -e '.[ros,plots,test,fast]'
    touch "$stamp"
fi
