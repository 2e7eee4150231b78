#!/usr/bin/env bash
# Set up (first time) and launch the viewer on the built-in synthetic scene.
# Extra arguments go to gs4-app, e.g. scripts/app.sh --port 8081 --data synthetic:seed=7
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/scripts/setup.sh"
exec gs4-app --data synthetic "$@"
