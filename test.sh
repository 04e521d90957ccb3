#!/usr/bin/env bash
# Run the whole test suite (unit, integration, ruff and mypy), setting up .venv first.
# Extra arguments go to pytest, e.g. ./test.sh -m "not slow".
set -euo pipefail
cd "$(dirname "$0")"
source scripts/bootstrap.sh dev
exec python -m pytest "$@"
