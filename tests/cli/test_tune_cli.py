"""``sdre-tune tune``: a real study on a SQLite file, resume, export, and bad input."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pytest
import yaml

from tests.cli.conftest import assert_one_line_error, run_cli
from tuner.storage import STUDY_SPEC


def test_tune_export_resume_and_resimulate(tmp_path: Path) -> None:
    db = tmp_path / "studies.db"
    common = (
        "tune",
        "--scenario",
        "station-dist",
        "--sampler",
        "ga",
        "--seed",
        "2",
        "--storage",
        f"sqlite:///{db}",
        "--duration",
        "5",
        "--study",
        "cli1",
    )
    p = run_cli(*common, "--trials", "6", "--export", str(tmp_path / "best.yaml"))
    assert p.returncode == 0, p.stderr
    assert "study cli1" in p.stdout and "paper's gains: value" in p.stdout
    assert (tmp_path / "best.yaml").read_text().startswith("Q: ")
    again = run_cli(*common, "--trials", "8")
    assert again.returncode == 0, again.stderr
    assert "resuming study 'cli1': 6 of 8 trials done" in again.stderr
    assert "8 trials" in again.stdout
    sim = run_cli(
        "simulate",
        "--scenario",
        "station-dist",
        "--duration",
        "5",
        "--json",
        "--gains",
        str(tmp_path / "best.yaml"),
    )
    assert sim.returncode == 0, sim.stderr
    assert json.loads(sim.stdout)["diverged"] is False


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("--sampler", "annealing"), "unknown sampler 'annealing'"),
        (("--scenario", "moon"), "unknown scenario 'moon'"),
        (("--trials", "0"), "n_trials: Value error, must be between 1 and"),
        (("--jobs", "0"), "--jobs"),
        (("--storage", "nosuchdb://x"), "cannot open storage"),
        (("--sampler", "ga", "--objective", "multi"), "single-objective"),
        (("--study", "a/b"), "name"),
        (("--weight", "bogus=1"), "give NAME=W with NAME one of error, attitude"),
        (("--weight", "variation=x"), "'x' is not a number"),
        (("--weight", "variation=-1"), "weights.variation: Value error, must be a finite"),
        (("--failure-value", "1"), "failure_value: Value error, must be between 10"),
        (("--peak-cap", "0"), "peak_cap: Value error, must be between 0.1"),
        (("--warm-start", "nosuch:3"), "warm start: no study named 'nosuch'"),
        (("--warm-start", "x:5000"), "N must be between 1 and 1000"),
    ],
)
def test_tune_bad_input(tmp_path: Path, args: tuple[str, ...], needle: str) -> None:
    base = {
        "--scenario": "station-dist",
        "--trials": "3",
        "--storage": f"sqlite:///{tmp_path / 'x.db'}",
        "--duration": "5",
    }
    for i in range(0, len(args), 2):
        base[args[i]] = args[i + 1]
    flat = [v for kv in base.items() for v in kv]
    assert_one_line_error(run_cli("tune", *flat), needle)


def test_tune_takes_simulates_loop_options(tmp_path: Path) -> None:
    # The loop options of simulate become the study's loop: its stored spec, the export's
    # provenance, and the paper's trial flown in that loop (the same error as simulate's).
    db, out = tmp_path / "loop.db", tmp_path / "best.json"
    loop = ("--delay", "0.05", "--thruster-lag", "0.1", "--solve-period", "0.02")
    p = run_cli(
        "tune", "--scenario", "station-dist", "--trials", "2", "--duration", "4",
        "--storage", f"sqlite:///{db}", "--study", "lp", "--no-progress",
        "--export", str(out), "--format", "json", *loop,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    import optuna

    study = optuna.load_study(study_name="lp", storage=f"sqlite:///{db}")
    want = {"delay": 0.05, "thruster_lag": [0.1], "solve_period": 0.02}
    stored_loop = json.loads(study.user_attrs[STUDY_SPEC])["loop"]
    assert {k: v for k, v in stored_loop.items() if v is not None} == want
    assert json.loads(out.read_text())["provenance"]["loop"] == want
    paper = next(t for t in study.trials if t.user_attrs.get("paper"))
    stored = paper.user_attrs["metrics"]["station-dist"]["max_error"]["x"]
    sim = run_cli("simulate", "--scenario", "station-dist", "--duration", "4", "--json", *loop)
    assert sim.returncode == 0, sim.stderr
    assert json.loads(sim.stdout)["max_error"]["x"] == pytest.approx(stored, rel=1e-9)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("--delay", "-1"), "loop.delay"),
        (("--solve-period", "0.015"), "solve_period must be a multiple of dt"),
        (("--plant", "mine.toml"), "--plant"),
        (("--thruster-lag", "1,2"), "--thruster-lag takes 1 or 6 numbers"),
    ],
)
def test_tune_bad_loop_options(tmp_path: Path, args: tuple[str, ...], needle: str) -> None:
    db = f"sqlite:///{tmp_path / 'x.db'}"
    p = run_cli("tune", "--scenario", "station", "--trials", "2", "--storage", db, *args)
    assert_one_line_error(p, needle)


@pytest.mark.parametrize(
    ("space", "needle"),
    [
        ("bounds: {q_x: [10, 1]}\n", "empty or inverted"),
        ("tied: [[q_x, q_nope]]\n", "unknown entry 'q_nope'"),
        ("bounds: {q_x: [1, 2\n", "cannot read search space"),
        ("- 1\n- 2\n", "a search space is a mapping"),
    ],
)
def test_tune_bad_space_file(tmp_path: Path, space: str, needle: str) -> None:
    f = tmp_path / "space.yaml"
    f.write_text(space)
    p = run_cli(
        "tune",
        "--scenario",
        "station-dist",
        "--trials",
        "2",
        "--space",
        str(f),
        "--storage",
        f"sqlite:///{tmp_path / 'x.db'}",
    )
    assert_one_line_error(p, needle)


def test_tune_refuses_group_bounds_past_the_loop_settings(tmp_path: Path) -> None:
    f = tmp_path / "space.yaml"
    f.write_text("bounds: {filter.q_lin: [1.0e-9, 1]}\n")
    db = f"sqlite:///{tmp_path / 'x.db'}"
    args = ("--scenario", "station", "--group", "filter", "--space", str(f), "--storage", db)
    p = run_cli("tune", "--trials", "2", *args)
    assert_one_line_error(p, "within the bounds of the loop setting filter_q_lin")


PLUGIN = """
from tuner.candidate import Entry, Group, register

register(Group("clilag", "Thruster lag", (Entry("tau", "s", "lag", 0.02, 0.4, 0.1),),
               apply=lambda sc, v: sc.with_overrides(thruster_lag=[v["tau"]])))
"""


def test_tune_a_plugin_group_export_and_fly_it_again(tmp_path: Path) -> None:
    (tmp_path / "clilag_plugin.py").write_text(PLUGIN)
    path = os.pathsep.join(p for p in (str(tmp_path), os.environ.get("PYTHONPATH")) if p)
    env = {"SDRE_TUNE_PLUGINS": "clilag_plugin", "PYTHONPATH": path}
    listed = run_cli("groups", "--json", env=env)
    assert listed.returncode == 0, listed.stderr
    names = [g["name"] for g in json.loads(listed.stdout)]
    assert names == ["gains", "filter", "command", "clilag"]
    out = tmp_path / "best.yaml"
    p = run_cli(
        "tune",
        "--scenario",
        "station",
        "--sampler",
        "random",
        "--seed",
        "1",
        "--trials",
        "4",
        "--duration",
        "3",
        "--group",
        "clilag",
        "--storage",
        f"sqlite:///{tmp_path / 's.db'}",
        "--export",
        str(out),
        "--no-progress",
        env=env,
    )
    assert p.returncode == 0, p.stderr
    assert "clilag: tau = " in p.stdout
    tau = yaml_load(out)["clilag"]["tau"]
    assert 0.02 <= tau <= 0.4
    # The exported file flies the lag it was tuned with: without its group section, the
    # same gains fly the scenario's own loop (no lag) and track differently.
    doc = yaml_load(out)
    bare = tmp_path / "bare.yaml"
    bare.write_text(yaml.safe_dump({"Q": doc["Q"], "R": doc["R"]}))
    iae = []
    for f in (out, bare):
        sim = run_cli(
            "simulate",
            "--scenario",
            "station",
            "--gains",
            str(f),
            "--duration",
            "3",
            "--json",
            env=env,
        )
        assert sim.returncode == 0, sim.stderr
        iae.append(json.loads(sim.stdout)["iae_position"])
    assert iae[0] != iae[1]
    unknown = run_cli(
        "tune",
        "--scenario",
        "station",
        "--group",
        "nope",
        "--trials",
        "1",
        "--storage",
        f"sqlite:///{tmp_path / 't.db'}",
    )
    assert_one_line_error(unknown, "unknown parameter group 'nope'")


def yaml_load(path: Path) -> dict[str, Any]:
    doc = yaml.safe_load(path.read_text())
    assert isinstance(doc, dict)
    return doc


def test_objective_options_reach_the_study(tmp_path: Path) -> None:
    import optuna

    db = f"sqlite:///{tmp_path / 'w.db'}"
    args = ("--scenario", "station", "--duration", "3", "--trials", "2", "--storage", db)
    extra = ("--weight", "variation=0.5", "--weight", "saturation=1", "--failure-value", "1000")
    plain = run_cli("tune", *args, "--study", "plain", "--no-progress")
    weighted = run_cli("tune", *args, *extra, "--peak-cap", "5", "--study", "w", "--no-progress")
    assert plain.returncode == 0 and weighted.returncode == 0, weighted.stderr
    spec = json.loads(optuna.load_study(study_name="w", storage=db).user_attrs[STUDY_SPEC])
    assert spec["objective"]["weights"]["variation"] == 0.5
    assert spec["objective"]["weights"]["saturation"] == 1.0
    assert spec["objective"]["weights"]["error"] == 1.0  # the others keep their defaults
    assert spec["objective"]["failure_value"] == 1000 and spec["objective"]["peak_cap"] == 5

    # The weights change the score of the same (paper's) candidate.
    def paper_value(text: str) -> str:
        return next(line for line in text.splitlines() if "paper's gains: value" in line)

    assert paper_value(plain.stdout) != paper_value(weighted.stdout)
