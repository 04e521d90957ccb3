"""One stored spec in the service: ``StudyRow.spec``, read through ``api.specs.spec_of`` only,
validated where it enters (``api.uploads.resolve_study``)."""

from __future__ import annotations

import ast
from pathlib import Path

from api.schemas import StudyIn
from api.specs import spec_of
from tuner.study import StudySpec

API = Path(__file__).parents[2] / "api"

#: Where a spec may be parsed: where it enters (the request) and where it is read (spec_of).
PARSERS = {"uploads.py", "specs.py"}


def _calls(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if (
            isinstance(node, ast.Attribute)
            and node.attr in ("parse", "model_validate", "from_stored")
            and isinstance(node.value, ast.Name)
            and node.value.id == "StudySpec"
        ):
            out.append((node.lineno, f"StudySpec.{node.attr}"))
        if isinstance(node, ast.Attribute) and node.attr in ("STUDY_SPEC", "stored_spec"):
            out.append((node.lineno, node.attr))
    return out


def test_the_service_parses_a_spec_where_it_enters_and_reads_it_in_one_place() -> None:
    found = [
        f"{p.relative_to(API.parent)}:{line}: {what}"
        for p in sorted(API.rglob("*.py"))
        if p.name not in PARSERS
        for line, what in _calls(p)
    ]
    assert found == [], "read a stored spec with api.specs.spec_of: " + "; ".join(found)


def test_the_scan_finds_a_second_reading(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text("from tuner import storage as st\nx = st.STUDY_SPEC\nStudySpec.parse({})\n")
    assert [w for _, w in _calls(probe)] == ["STUDY_SPEC", "StudySpec.parse"]


def test_a_stored_spec_is_parsed_once_per_process() -> None:
    stored = StudySpec.parse({"name": "once", "scenarios": ["station"]}).model_dump(mode="json")
    assert spec_of(stored) is spec_of(dict(stored))


def test_the_rest_input_is_not_the_domain_spec() -> None:
    assert not issubclass(StudyIn, StudySpec)
    # Every setting of the spec is in the input (and so in the OpenAPI schema).
    assert set(StudyIn.model_fields) == set(StudySpec.model_fields)
    # A missions list may name an upload; the domain spec takes documents only.
    assert StudyIn.model_validate({"name": "x", "missions": ["abc123"]}).missions == ["abc123"]


def test_a_row_of_version_1_is_read_in_its_old_meaning() -> None:
    # A row written before specs carried a version: its "typical" sensors were the white
    # noise that is "raw" today, not the multi-rate suite.
    new = StudySpec.parse({"name": "v", "scenarios": ["station"], "loop": {"sensors": "raw"}})
    row = new.stored()
    assert row["spec_version"] == 2
    v1 = {k: v for k, v in row.items() if k != "spec_version"}
    v1["loop"] = {**v1["loop"], "sensors": "typical"}
    assert spec_of(v1) == new
    assert spec_of({**v1, "spec_version": 2}).loop.sensors == "typical"
