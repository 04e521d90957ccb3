"""The loop's settings are described once (sim_core.loop_settings): every place that takes
one is built from that table or agrees with it."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from sdre_tune.cli import cli
from sim_core import ScenarioError, get_scenario
from sim_core.loop_settings import LOOP, LOOP_SETTINGS, describe, markdown
from sim_core.mission import LOOP_KEYS
from sim_core.realism import SENSOR_PRESETS
from sim_core.scenarios import Scenario
from sim_core.sensors import SUITES
from tuner.loop import LoopSpec

NAMES = [s.name for s in LOOP_SETTINGS]
ROOT = Path(__file__).parents[2]


def test_the_mission_reader_takes_exactly_the_settings() -> None:
    assert set(NAMES) == LOOP_KEYS


def test_the_rest_model_has_the_settings_with_their_help_and_bounds() -> None:
    fields = LoopSpec.model_fields
    assert list(fields) == NAMES
    for name, f in fields.items():
        assert f.description == describe(name), name
    schema = LoopSpec.model_json_schema()["properties"]
    for name in ("noise_seed", "delay"):
        number = next(a for a in schema[name]["anyOf"] if a.get("type") != "null")
        assert (number["minimum"], number["maximum"]) == (LOOP[name].low, LOOP[name].high)
    sensors = next(a for a in schema["sensors"]["anyOf"] if a.get("type") != "null")
    assert tuple(sensors["enum"]) == LOOP["sensors"].choices == (*SENSOR_PRESETS, *SUITES)


def test_the_cli_has_an_option_per_setting_with_its_help() -> None:
    simulate = cli.commands["simulate"]
    options = {p.opts[0]: p for p in simulate.params if p.opts[0].startswith("--")}
    for s in LOOP_SETTINGS:
        assert s.option in options, s.option
        assert options[s.option].help == describe(s.name)


def test_every_setting_but_the_preset_is_a_scenario_field_with_its_default() -> None:
    fields = {f.name: f for f in dataclasses.fields(Scenario)}
    sc = get_scenario("station")  # a scenario with the loop off
    for s in LOOP_SETTINGS:
        if s.name == "sensors":
            continue  # a preset of sensor_noise
        assert s.name in fields, s.name
        assert getattr(sc, s.name) == s.default, s.name


@pytest.mark.parametrize("name", ["noise_seed", "delay", "thruster_lag", "current"])
def test_a_scenario_refuses_a_setting_beyond_its_bounds(name: str) -> None:
    s = LOOP[name]
    assert s.high is not None
    value: object = int(s.high) + 1 if s.shape == "integer" else s.high * 2 + 1
    if s.shape == "vector3":
        value = (value, 0.0, 0.0)
    with pytest.raises(ScenarioError, match=re.escape(f"{name} must be between")):
        get_scenario("station", **{name: value})


def test_the_docs_table_is_current() -> None:
    text = (ROOT / "docs" / "reference" / "missions.md").read_text()
    table = re.search(r"<!-- loop-settings:[^>]*-->\n(.*?)\n<!-- /loop-settings -->", text, re.S)
    assert table is not None
    assert table.group(1) == markdown(), (
        "docs/reference/missions.md: paste sim_core.loop_settings.markdown()"
    )


def test_a_mission_names_a_bundled_plant_only() -> None:
    import yaml

    from sim_core.mission import scenario_from_mission

    doc = yaml.safe_load((ROOT / "examples" / "bluerov2-survey.yaml").read_text())
    sc = scenario_from_mission({**doc, "loop": {"plant": "proteo"}})
    assert sc.plant == "proteo"
    with pytest.raises(ScenarioError, match="plant must be one of"):
        scenario_from_mission({**doc, "loop": {"plant": "/etc/passwd"}})
