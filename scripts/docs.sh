#!/usr/bin/env bash
# Build or serve the documentation site (mkdocs.yml, docs/), setting up .venv with the dev
# tools (MkDocs, Material, mkdocstrings, mkdocs-click) first.
#   scripts/docs.sh serve   # http://127.0.0.1:8001, rebuilt on every change
#   scripts/docs.sh build   # writes site/ (strict: a warning fails); serve it with any
#                           # static server, e.g. python3 -m http.server -d site 8001
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/bootstrap.sh dev
cmd="${1:-serve}"
shift || true
case "$cmd" in
  serve) exec mkdocs serve --dev-addr 127.0.0.1:8001 "$@" ;;
  build) exec mkdocs build "$@" ;;
  *) echo "sdre-tune: error: scripts/docs.sh serve|build, got '$cmd'" >&2; exit 2 ;;
esac
