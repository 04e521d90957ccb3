"""Property-based fuzzing of the REST API from its own OpenAPI schema (schemathesis).

Every operation gets generated requests, valid and invalid, against the app on a real SQLite
file: none may answer 500, and every answer must match the schema (status code, content
type, body). The number of cases per operation and mode is ``SDRE_TUNE_FUZZ_EXAMPLES``
(default 100). (Schemathesis's pytest plugin does not run on this pytest, so the Hypothesis
strategies of its operations are driven directly.)
"""

from __future__ import annotations

import os
from typing import Any

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from schemathesis import GenerationMode, checks
from schemathesis.specs.openapi import checks as openapi_checks

from api.app import create_app
from api.settings import Settings
from api.worker import Worker

FUZZ_EXAMPLES = int(os.environ.get("SDRE_TUNE_FUZZ_EXAMPLES", "100"))
CHECKS = [
    checks.not_a_server_error,
    openapi_checks.status_code_conformance,
    openapi_checks.content_type_conformance,
    openapi_checks.response_schema_conformance,
]

#: Every operation of the API. Listed here so that the tests can be parametrized before the
#: app exists (it is made in a fixture); the first test checks that it is the schema's list.
LABELS = (
    "GET /api/v1/healthz",
    "GET /api/v1/meta",
    "GET /api/v1/studies",
    "GET /api/v1/studies/{study_id}",
    "GET /api/v1/studies/{study_id}/best",
    "GET /api/v1/studies/{study_id}/export",
    "GET /api/v1/studies/{study_id}/export.yaml",
    "GET /api/v1/studies/{study_id}/summary",
    "GET /api/v1/studies/{study_id}/trials",
    "GET /api/v1/studies/{study_id}/trials/{number}",
    "GET /api/v1/studies/{study_id}/trials/{number}/trajectory",
    "POST /api/v1/simulate",
    "POST /api/v1/studies",
    "POST /api/v1/studies/{study_id}/cancel",
    "GET /api/v1/studies/{study_id}/trials/{number}/certification",
    "POST /api/v1/studies/{study_id}/trials/{number}/certify",
    "GET /api/v1/vehicles",
    "POST /api/v1/vehicles",
    "GET /api/v1/vehicles/{ref}",
    "GET /api/v1/missions",
    "POST /api/v1/missions",
    "GET /api/v1/missions/{ref}",
    "GET /api/v1/jobs",
    "GET /api/v1/jobs/{job_id}",
    "POST /api/v1/jobs/{job_id}/cancel",
    "POST /api/v1/certify",
    "POST /api/v1/identify",
)

#: Operations whose valid cases queue jobs: fewer cases (each valid one is a job, refused
#: with a 429 once the queue's bound is reached, which the schema documents).
FEWER = {
    "POST /api/v1/studies/{study_id}/trials/{number}/certify": 20,
    "POST /api/v1/certify": 40,
    "POST /api/v1/identify": 20,
}


@pytest.fixture(scope="module")
def operations(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The app on a fresh SQLite file with real data behind the small ids Hypothesis tries
    first (a finished study and a queued one), and its operations by label."""
    db = f"sqlite:///{tmp_path_factory.mktemp('fuzz') / 'fuzz.db'}"
    app = create_app(Settings(db_url=db))
    with TestClient(app) as c:
        for name, n in (("fuzz-done", 3), ("fuzz-queued", 5)):
            r = c.post(
                "/api/v1/studies",
                json={
                    "name": name,
                    "scenarios": ["station"],
                    "n_trials": n,
                    "duration": 5.0,
                    "sampler": "random",
                },
            )
            assert r.status_code == 201, r.text
            if name == "fuzz-done":
                Worker(db, poll=0.1).run(exit_when_idle=True)
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    return {r.ok().label: r.ok() for r in schema.get_all_operations()}


def test_every_route_is_in_the_schema(operations: dict[str, Any]) -> None:
    assert sorted(operations) == sorted(LABELS)


@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE])
@pytest.mark.parametrize("label", LABELS)
def test_operation_conforms_to_its_schema(
    operations: dict[str, Any], label: str, mode: GenerationMode
) -> None:
    tried = 0
    op = operations[label]

    @given(op.as_strategy(generation_mode=mode))
    @settings(
        max_examples=min(FUZZ_EXAMPLES, FEWER.get(label, FUZZ_EXAMPLES)),
        deadline=None,
        suppress_health_check=list(HealthCheck),
        derandomize=True,
        database=None,
    )
    def run(case: schemathesis.Case) -> None:
        nonlocal tried
        tried += 1
        case.call_and_validate(checks=CHECKS)

    has_input = any(len(x) for x in (op.path_parameters, op.query, op.body))
    if mode == GenerationMode.NEGATIVE and not has_input:
        pytest.skip("no parameters or body: no invalid request to generate")
    run()
    assert tried >= 1
    print(f"{label} [{mode.value}]: {tried} cases")
