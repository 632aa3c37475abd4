#!/usr/bin/env bash
# Set up (if needed) and run the fast test suite on 2 cores. Extra arguments go to pytest (e.g. -m slow).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/python -m pytest -n 2 "$@"
