#!/usr/bin/env bash
# Rebuild api/dashboard/plotly.min.js, the dashboard's Plotly: plotly.js's core (scatter) with the
# box and parcoords traces, minified by esbuild the way plotly.js's own esbuild-config.js builds
# its dist files (regl aliased to @plotly/regl, `global` as `window`). The versions are pinned in
# package.json and package-lock.json; to move to a newer plotly.js, change it there, run this,
# and run the browser tests (tests/dashboard/). Needs node and npm (the npm registry); the
# service and the tests need neither, since the built file is committed.
set -euo pipefail
cd "$(dirname "$0")"
npm ci --no-audit --no-fund --loglevel=error
version=$(node -p "require('plotly.js/package.json').version")
npx esbuild index.js --bundle --minify --format=iife --global-name=Plotly --target=es2016 \
    --alias:regl=@plotly/regl --define:global=window --define:define.amd=false \
    --loader:.css=empty --legal-comments=eof \
    --banner:js="/* plotly.js v$version (core, box, parcoords), built by scripts/plotly-bundle/build.sh. Copyright 2012-2026, Plotly, Inc. MIT license; the bundled packages' notices are at the end. */" \
    --outfile=../../api/dashboard/plotly.min.js
