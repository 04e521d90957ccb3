"""``--vehicle`` and ``--mission`` on the command line, ``vehicle check`` and ``mission check``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from sim_core import dump_gains, get_scenario, simulate
from sim_core.mission import load_mission
from tests.cli.conftest import assert_one_line_error, run_cli

ROOT = Path(__file__).parents[2]
SURVEY = ROOT / "examples" / "bluerov2-survey.yaml"


def test_vehicle_check_prints_what_it_read() -> None:
    p = run_cli("vehicle", "check", "bluerov2-heavy")
    assert p.returncode == 0, p.stderr
    assert "von Benzon" in p.stdout and "X 129.7" in p.stdout and "net -0.982 N" in p.stdout
    assert "thrusters        8" in p.stdout and "always given     X 46.71" in p.stdout
    box = run_cli("vehicle", "check", "bluerov2-heavy-box")
    assert box.returncode == 0 and "thruster limits  X 37.9" in box.stdout
    assert "axis capacity" not in box.stdout
    j = json.loads(run_cli("vehicle", "check", "proteo-paper-literal", "--json").stdout)
    assert j["linear_damping"]["Y_v"] == 135.09 and j["energy_injecting_damping"] is True


def test_mission_check_prints_the_scenario() -> None:
    p = run_cli("mission", "check", str(SURVEY), "--json")
    assert p.returncode == 0, p.stderr
    j = json.loads(p.stdout)
    assert j["reference"] == "lawnmower" and j["vehicle"] == "bluerov2-heavy"
    assert j["baseline"] == "bryson" and j["max_speed"] == pytest.approx(0.3)
    assert j["extent"]["y"] == pytest.approx([0.0, 4.0]) and j["extent"]["z"] == [5.0, 5.0]


def test_simulate_a_mission_with_a_vehicle_file(tmp_path: Path) -> None:
    # A user's copy of the bundled vehicle, with its own name: the same run.
    text = (ROOT / "sim_core" / "data" / "bluerov2-heavy.toml").read_text()
    mine = tmp_path / "my-rov.toml"
    mine.write_text(text.replace('name = "bluerov2-heavy"', 'name = "my-rov"'))
    a = run_cli("simulate", "--mission", str(SURVEY), "--duration", "4", "--json")
    b = run_cli(
        "simulate", "--mission", str(SURVEY), "--vehicle", str(mine), "--duration", "4", "--json"
    )
    assert a.returncode == 0 and b.returncode == 0, a.stderr + b.stderr
    ja, jb = json.loads(a.stdout), json.loads(b.stdout)
    assert jb["vehicle"] == "my-rov" and ja["vehicle"] == "bluerov2-heavy"
    assert ja["max_error"] == jb["max_error"]
    # The library's run of the same mission gives the CLI's numbers.
    lib = simulate(load_mission(SURVEY).with_overrides(duration=4.0))
    assert lib.metrics.max_error == pytest.approx(ja["max_error"], rel=1e-12)


def test_simulate_a_named_scenario_on_another_vehicle() -> None:
    p = run_cli(
        "simulate",
        "--scenario",
        "station",
        "--vehicle",
        "bluerov2-heavy",
        "--duration",
        "3",
        "--json",
    )
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["vehicle"] == "bluerov2-heavy"


def test_tune_on_a_mission_and_resimulate_the_export(tmp_path: Path) -> None:
    doc = yaml.safe_load(SURVEY.read_text())
    doc["duration"] = 4.0
    mission = tmp_path / "short.yaml"
    mission.write_text(yaml.safe_dump(doc))
    out = tmp_path / "tuned.yaml"
    p = run_cli(
        "tune",
        "--mission",
        str(mission),
        "--sampler",
        "random",
        "--trials",
        "4",
        "--seed",
        "1",
        "--storage",
        f"sqlite:///{tmp_path / 't.db'}",
        "--export",
        str(out),
        "--no-progress",
    )
    assert p.returncode == 0, p.stderr
    exported = yaml.safe_load(out.read_text())
    prov = exported["provenance"]
    assert prov["scenarios"] == ["bluerov2-survey"]
    assert (
        prov["missions"][0]["name"] == "bluerov2-survey" and len(prov["missions"][0]["hash"]) == 16
    )
    r = run_cli("simulate", "--mission", str(mission), "--gains", str(out), "--json")
    assert r.returncode == 0, r.stderr
    metrics = prov["metrics"]["bluerov2-survey"]
    assert json.loads(r.stdout)["max_error"]["x"] == pytest.approx(
        metrics["max_error"]["x"], rel=1e-9
    )


def test_certify_a_mission(tmp_path: Path) -> None:
    doc = yaml.safe_load(SURVEY.read_text())
    doc["duration"] = 3.0
    mission = tmp_path / "m.yaml"
    mission.write_text(yaml.safe_dump(doc))
    gains = tmp_path / "g.yaml"
    gains.write_text(dump_gains(load_mission(mission).paper_gains))
    p = run_cli("certify", str(gains), "--mission", str(mission), "--conditions", "3", "--json")
    assert p.returncode == 0, p.stderr
    report = json.loads(p.stdout)
    assert set(report["gains"]) == {"baseline (Bryson)", "g.yaml"}


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("vehicle", "check", "/no/such.toml"), "no such parameter file"),
        (("mission", "check", "/no/such.yaml"), "no such mission file"),
        (("simulate", "--scenario", "station", "--mission", "x.yaml"), "one of the two"),
        (("tune", "--sampler", "random"), "name a scenario (--scenario) or give a mission"),
        (("certify", "g.yaml", "--conditions", "2"), "no such gains file"),
    ],
)
def test_bad_mission_and_vehicle_arguments(args: tuple[str, ...], needle: str) -> None:
    assert_one_line_error(run_cli(*args), needle)


@pytest.mark.parametrize(
    ("vehicle", "mission", "needle"),
    [
        ("[rigid_body]\nm = -1\n", None, "rigid_body.m must be positive"),
        (None, "name: bad\nreference: {kind: zigzag}\n", "unknown kind 'zigzag'"),
        (
            None,
            "name: bad\nreference:\n  kind: setpoint\n  waypoints:\n"
            "    - {position: [0, 0, 0], time: 5}\n    - {position: [1, 0, 0], time: 2}\n",
            "waypoints out of order",
        ),
        (
            None,
            "name: bad\nreference:\n  kind: samples\n  csv: |\n    t,x,y,z\n    0,0,0,0\n",
            "lacks column(s) phi, theta, psi",
        ),
    ],
)
def test_bad_files_are_one_line_errors(
    tmp_path: Path, vehicle: str | None, mission: str | None, needle: str
) -> None:
    if vehicle is not None:
        path = tmp_path / "v.toml"
        base = (ROOT / "sim_core" / "data" / "proteo.toml").read_text()
        path.write_text(base.replace("m = 142.0", "m = -1.0") if "m = -1" in vehicle else vehicle)
        p = run_cli("vehicle", "check", str(path))
    else:
        path = tmp_path / "m.yaml"
        path.write_text(mission or "")
        p = run_cli("simulate", "--mission", str(path))
    assert_one_line_error(p, needle)


def test_named_scenarios_are_unchanged_through_the_cli() -> None:
    p = run_cli("simulate", "--scenario", "spiral-path", "--duration", "5", "--json")
    lib = simulate(get_scenario("spiral-path", duration=5.0))
    assert json.loads(p.stdout)["max_error"] == pytest.approx(lib.metrics.max_error, rel=1e-12)
