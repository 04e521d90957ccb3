#!/usr/bin/env bash
# Run sdre-tune, setting up .venv first if needed.
#   ./run.sh               the main job (reproduce the paper's tables for now)
#   ./run.sh simulate ...  any sdre-tune command
set -euo pipefail
cd "$(dirname "$0")"
source scripts/bootstrap.sh ""
if [ "$#" -eq 0 ]; then
  set -- reproduce
fi
exec sdre-tune "$@"
