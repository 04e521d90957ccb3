"""A loop setting added by an installed plug-in (a toy row and its stage, written by the test;
no project file names it) is read by the mission reader, validated by ``LoopSpec``, offered by
``simulate`` and ``tune`` and flown by both engines and the lockstep lanes, which agree.
(The launch form's field: ``tests/dashboard/test_loop_plugin_form.py``.)"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import optuna
import pytest

from tests.cli.conftest import assert_one_line_error, run_cli
from tests.loop_plugin import BROKEN, install_toy
from tuner.storage import STUDY_SPEC

ROOT = Path(__file__).parents[2]

#: Run in a process that has the toy installed: what the library makes of the toy's row.
PROBE = r"""
import json, sys
import numpy as np
from sim_core import ScenarioError, get_scenario
from sim_core.loop_settings import LOOP, PLUGIN_SETTINGS
from sim_core.mission import load_mission
from sim_core.simulate import simulate, simulate_conditions
from tuner.loop import LoopSpec

out = {"plugins": [s.name for s in PLUGIN_SETTINGS]}
sc = load_mission(sys.argv[1])
out["mission"] = dict(sc.plugin_settings)
out["summary"] = sc.loop_summary()["toy_lag"]
fast, ref = simulate(sc, engine="fast"), simulate(sc, engine="reference")
out["engines"] = float(np.abs(fast.x - ref.x).max())
out["tau_engines"] = float(np.abs(fast.tau - ref.tau).max())
plain = simulate(get_scenario("station", duration=sc.duration), engine="fast")
out["changed"] = float(np.abs(plain.x - fast.x).max())
out["final"] = fast.x[-1, :6:2].tolist()
# The lanes, two conditions that differ in noise (per condition) and share the toy.
lanes = [sc.with_overrides(sensor_noise=(0.01, 0, 0, 0), noise_seed=i) for i in (1, 2, 3)]
runs = simulate_conditions(lanes, sc.paper_gains, engine="fast")
out["lanes"] = max(
    float(np.abs(r.x - simulate(s, engine="reference").x).max()) for s, r in zip(lanes, runs)
)
out["spec"] = LoopSpec.parse({"toy_lag": 0.3}).overrides()
for bad in ({"toy_lag": 5}, {"toy_lag": "x"}):
    try:
        LoopSpec.parse(bad)
    except ScenarioError as exc:
        out.setdefault("spec_errors", []).append(str(exc))
try:
    get_scenario("station", toy_lag=-1.0)
except ScenarioError as exc:
    out["scenario_error"] = str(exc)
if "toy_two" in LOOP:
    two = sc.with_overrides(toy_two=0.1)
    try:
        simulate(two, engine="fast")
    except ScenarioError as exc:
        out["two_fast"] = str(exc)
    out["two_reference"] = simulate(two, engine="reference").diverged
print(json.dumps(out))
"""


def _probe(tmp_path: Path, env: dict[str, str]) -> dict[str, Any]:
    mission = tmp_path / "toy.yaml"
    text = (ROOT / "sim_core" / "data" / "missions" / "station.yaml").read_text()
    mission.write_text(text.replace("duration: 60.0", "duration: 6.0") + "loop:\n  toy_lag: 0.3\n")
    p = subprocess.run(
        [sys.executable, "-c", PROBE, str(mission)],
        capture_output=True,
        text=True,
        env={**os.environ, **env},
        cwd=tmp_path,
        timeout=900,
        check=False,
    )
    assert p.returncode == 0, p.stderr
    out: dict[str, Any] = json.loads(p.stdout)
    return out


def test_a_plugin_setting_is_read_checked_and_flown_by_both_engines(tmp_path: Path) -> None:
    out = _probe(tmp_path, install_toy(tmp_path / "site"))
    assert out["plugins"] == ["toy_lag"]
    assert out["mission"] == {"toy_lag": 0.3}
    assert out["summary"] == 0.3
    assert out["engines"] <= 1e-6 and out["tau_engines"] <= 1e-6
    assert out["lanes"] <= 1e-6
    assert out["changed"] > 1e-3  # the hidden lag moves the run
    assert out["spec"] == {"toy_lag": 0.3}
    assert len(out["spec_errors"]) == 2
    assert all(e.startswith("toy_lag: ") and "\n" not in e for e in out["spec_errors"]), out
    assert "toy_lag must be between 0 and 2 s, got -1.0" in out["scenario_error"]


def test_two_plugin_stages_fly_on_the_reference_engine_only(tmp_path: Path) -> None:
    site = tmp_path / "site"
    env = install_toy(site)
    install_toy(site, name="sdre_toy_two", setting="toy_two")
    out = _probe(tmp_path, env)
    assert out["plugins"] == ["toy_lag", "toy_two"]
    assert "the fast engine flies one plug-in setting's stage in a run" in out["two_fast"]
    assert out["two_reference"] is False


def test_simulate_and_tune_offer_the_plugin_setting(tmp_path: Path) -> None:
    env = install_toy(tmp_path / "site")
    helped = run_cli("simulate", "--help", env=env)
    assert "--toy-lag T" in helped.stdout
    assert "--toy-lag T" in run_cli("tune", "--help", env=env).stdout
    base = ("simulate", "--scenario", "station", "--duration", "4", "--json")
    runs = {}
    for engine in ("fast", "reference"):
        p = run_cli(*base, "--toy-lag", "0.3", "--engine", engine, env=env)
        assert p.returncode == 0, p.stderr
        runs[engine] = json.loads(p.stdout)
    plain = json.loads(run_cli(*base, env=env).stdout)
    assert runs["fast"]["iae_position"] == pytest.approx(runs["reference"]["iae_position"], 1e-6)
    assert runs["fast"]["iae_position"] != pytest.approx(plain["iae_position"], 1e-3)
    assert_one_line_error(
        run_cli(*base, "--toy-lag", "5", env=env),
        "toy_lag: Input should be less than or equal to 2",
    )
    db = tmp_path / "s.db"
    p = run_cli(
        "tune", "--scenario", "station", "--trials", "2", "--duration", "3", "--seed", "1",
        "--storage", f"sqlite:///{db}", "--study", "toy", "--no-progress",
        "--export", str(tmp_path / "best.json"), "--format", "json", "--toy-lag", "0.3",
        env=env,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    study = optuna.load_study(study_name="toy", storage=f"sqlite:///{db}")
    stored = json.loads(study.user_attrs[STUDY_SPEC])["loop"]
    assert stored["toy_lag"] == 0.3
    provenance = json.loads((tmp_path / "best.json").read_text())["provenance"]
    assert provenance["loop"] == {"toy_lag": 0.3}
    # The paper's trial flew in the toy's loop: the same error simulate gives with it.
    paper = next(t for t in study.trials if t.user_attrs.get("paper"))
    sim = run_cli("simulate", "--scenario", "station", "--duration", "3", "--json",
                  "--toy-lag", "0.3", env=env)  # fmt: skip
    got = paper.user_attrs["metrics"]["station"]["max_error"]["x"]
    assert json.loads(sim.stdout)["max_error"]["x"] == pytest.approx(got, rel=1e-9)


def test_a_broken_plugin_is_left_out_with_a_warning(tmp_path: Path) -> None:
    env = install_toy(tmp_path / "site", source=BROKEN)
    p = run_cli("simulate", "--scenario", "station", "--duration", "1", "--json", env=env)
    assert p.returncode == 0, p.stderr
    assert "plug-in 'toy_lag' not loaded: the toy is broken" in p.stderr
    assert "--toy-lag" not in run_cli("simulate", "--help", env=env).stdout
