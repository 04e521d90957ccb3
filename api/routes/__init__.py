"""The REST API's routes, one module per part of it (each an ``APIRouter``).

- ``service``: liveness and what a study can name (``/healthz``, ``/meta``);
- ``studies``: queue, list, show and cancel studies;
- ``results``: a study's best gains, run history, trajectories and YAML export;
- ``simulation``: run given gains on a scenario (at once within the inline budget, else a job);
- ``jobs``: follow, list and cancel jobs (simulations, certifications), certify given gains;
- ``library``: upload, list and fetch vehicle and mission files (stored by content hash).

A new route goes into the module of its part (or a new module listed in ``ROUTERS``); what
it depends on comes from ``api.deps``, what it answers is built in ``api.responses``.
"""

from fastapi import APIRouter

from api.routes import jobs, library, results, service, simulation, studies

#: Every router, in the order the OpenAPI document lists them.
ROUTERS: tuple[APIRouter, ...] = (
    service.router,
    studies.router,
    results.router,
    simulation.router,
    jobs.router,
    library.router,
)
