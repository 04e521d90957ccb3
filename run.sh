#!/usr/bin/env bash
# Run sdre-tune, setting up .venv first if needed.
#   ./run.sh               the main job: the tuning service (sdre-tune serve) on sqlite:///sdre-tune.db
#   ./run.sh simulate ...  any sdre-tune command
set -euo pipefail
cd "$(dirname "$0")"
source scripts/bootstrap.sh ""
if [ "$#" -eq 0 ]; then
  set -- serve
fi
exec sdre-tune "$@"
