#!/usr/bin/env bash
# The test command: set up .venv if needed, then run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/bootstrap.sh
exec .venv/bin/python -m pytest "$@"
