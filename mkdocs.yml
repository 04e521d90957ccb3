# The documentation site: MkDocs with the Material theme, built from docs/.
#   scripts/docs.sh serve   # http://127.0.0.1:8001, rebuilt on every change
#   scripts/docs.sh build   # site/ (strict: a broken link or reference fails the build)
# Offline by design: no web fonts (font: false), every script, style and the search index
# from the site itself; tests/docs check it. Not Material's "offline" plugin: it adds a
# polyfill for file:// pages from unpkg.com, a CDN; the site is served (even on loopback).
site_name: sdre-tune
site_description: Tune the Q/R weights of an SDRE controller for underwater vehicles.
docs_dir: docs
site_dir: site
use_directory_urls: false
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
theme:
  name: material
  font: false
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
hooks:
  - scripts/docs_hooks.py
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.details
  - mkdocs-click
not_in_nav: |
  /results/*/**
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - How-to guides:
      - how-to/index.md
      - Tune, certify and export the BlueROV2 Heavy (ROS 2): how-to/bluerov2-ros2.md
      - Your own vehicle and mission: how-to/own-vehicle.md
      - Identify your vehicle from its log: how-to/identify.md
      - Tune from the command line: how-to/tune.md
      - A robust study and its certification: how-to/robust.md
      - Run the service: how-to/service.md
      - The dashboard: how-to/dashboard.md
      - Deploy on PostgreSQL with compose: how-to/postgresql.md
      - Export to your vehicle's software: how-to/export.md
      - Open a study in Optuna's tools: how-to/optuna.md
      - Add a loop setting or a parameter group (plug-ins): how-to/plugins.md
  - Reference:
      - reference/index.md
      - Command line: reference/cli.md
      - REST API: reference/rest.md
      - Python API: reference/python.md
      - Files (gains, export, sensors): reference/files.md
      - Vehicle files: reference/vehicles.md
      - Identification logs: reference/logs.md
      - Mission files: reference/missions.md
      - Scenarios and metrics: reference/scenarios.md
  - Results:
      - results/index.md
      - Reproducing the paper: results/paper.md
      - The realistic loop: results/realistic-loop.md
      - The navigation loop: results/navigation.md
      - Identification from a log: results/identification.md
      - The thrusters a vehicle has: results/thrusters.md
      - Warm start: results/warm-start.md
      - "Robust studies: defaults and worst cases": results/adversarial.md
      - Samplers compared: results/samplers.md
      - Studies of 100,000 trials: results/scale.md
      - Scale history: results/scale-history.md
      - Reliability: results/reliability.md
      - Speed: results/speed.md
  - Architecture: architecture.md
  - Change log: changelog.md
  - Development: development.md
