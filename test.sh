#!/usr/bin/env bash
# Run the whole test suite (unit, integration, browser, ruff and mypy), setting up .venv and
# the system programs the tests drive (Chromium) first.
# Extra arguments go to pytest, e.g. ./test.sh -m "not slow".
# The tests run on every core (pytest-xdist: a worker process per core, a test file's tests
# on one worker, so its servers start once); SDRE_TUNE_TEST_WORKERS=0 runs them in one
# process. The fast engine is compiled first, once, for every process of the run.
set -euo pipefail
cd "$(dirname "$0")"
source scripts/bootstrap.sh dev
source scripts/system-deps.sh
# The project's bytecode, once: where PYTHONDONTWRITEBYTECODE is set (it is on the machines
# measured), no process writes it, so every process the tests start (servers, workers,
# commands: hundreds) compiled every module it imported from source (~0.15 s of CPU each).
python -m compileall -q -j 0 sim_core tuner api sdre_tune tests benchmarks
python -m sim_core.engines.warm
exec python -m pytest -n "${SDRE_TUNE_TEST_WORKERS:-auto}" --dist loadfile "$@"
