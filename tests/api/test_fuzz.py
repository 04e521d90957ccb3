"""Property-based fuzzing of the REST API from its own OpenAPI schema (schemathesis).

Every operation gets generated requests, valid and invalid, against the app on a real SQLite
file: none may answer 500, and every answer must match the schema (status code, content
type, body). The number of cases per operation and mode is ``SDRE_TUNE_FUZZ_EXAMPLES``
(default 100). (Schemathesis's pytest plugin does not run on this pytest, so the Hypothesis
strategies of its operations are driven directly.)
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from schemathesis import GenerationMode, checks
from schemathesis.specs.openapi import checks as openapi_checks

from api.app import create_app
from api.worker import Worker

FUZZ_EXAMPLES = int(os.environ.get("SDRE_TUNE_FUZZ_EXAMPLES", "100"))
CHECKS = [
    checks.not_a_server_error,
    openapi_checks.status_code_conformance,
    openapi_checks.content_type_conformance,
    openapi_checks.response_schema_conformance,
]

os.environ.pop("SDRE_TUNE_API_TOKEN", None)
_DB = f"sqlite:///{Path(tempfile.mkdtemp(prefix='sdre-fuzz-')) / 'fuzz.db'}"
_APP = create_app(_DB)
# Real data behind the small ids Hypothesis tries first: a finished study, a queued one.
with TestClient(_APP) as _c:
    for _name, _n in (("fuzz-done", 3), ("fuzz-queued", 5)):
        _c.post(
            "/api/v1/studies",
            json={
                "name": _name,
                "scenarios": ["station"],
                "n_trials": _n,
                "duration": 5.0,
                "sampler": "random",
            },
        )
        if _name == "fuzz-done":
            Worker(_DB, poll=0.1).run(exit_when_idle=True)
SCHEMA = schemathesis.openapi.from_asgi("/openapi.json", _APP)
OPERATIONS = {r.ok().label: r.ok() for r in SCHEMA.get_all_operations()}


def test_every_route_is_in_the_schema() -> None:
    assert len(OPERATIONS) == 12, sorted(OPERATIONS)
    assert "POST /api/v1/studies" in OPERATIONS and "POST /api/v1/simulate" in OPERATIONS


@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE])
@pytest.mark.parametrize("label", sorted(OPERATIONS))
def test_operation_conforms_to_its_schema(label: str, mode: GenerationMode) -> None:
    tried = 0

    @given(OPERATIONS[label].as_strategy(generation_mode=mode))
    @settings(
        max_examples=FUZZ_EXAMPLES,
        deadline=None,
        suppress_health_check=list(HealthCheck),
        derandomize=True,
        database=None,
    )
    def run(case: schemathesis.Case) -> None:
        nonlocal tried
        tried += 1
        case.call_and_validate(checks=CHECKS)

    op = OPERATIONS[label]
    has_input = any(len(x) for x in (op.path_parameters, op.query, op.body))
    if mode == GenerationMode.NEGATIVE and not has_input:
        pytest.skip("no parameters or body: no invalid request to generate")
    run()
    assert tried >= 1
    print(f"{label} [{mode.value}]: {tried} cases")
