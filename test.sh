#!/usr/bin/env bash
# Run the whole test suite (unit, integration, browser, ruff and mypy), setting up .venv and
# the system programs the tests drive (Chromium) first.
# Extra arguments go to pytest, e.g. ./test.sh -m "not slow".
set -euo pipefail
cd "$(dirname "$0")"
source scripts/bootstrap.sh dev
source scripts/system-deps.sh
exec python -m pytest "$@"
