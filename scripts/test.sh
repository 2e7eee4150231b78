#!/usr/bin/env bash
# Set up (first time, with test extras and Chromium) and run the whole test suite.
# Extra arguments go to pytest, e.g. scripts/test.sh -k render
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/scripts/setup.sh" --test
export OMP_WAIT_POLICY=PASSIVE
cd "$ROOT"
exec python -m pytest -q "$@"
