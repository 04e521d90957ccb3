"""The ``sdre-tune`` command line: simulate, reproduce, and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sim_core import PAPER_GAINS, dump_gains
from tests.cli.conftest import assert_one_line_error, run_cli

GOOD_Q = "[1000, 100, 1000, 100, 1000, 100, 1000, 100, 1000, 100, 1000, 100]"
NAN_Q = "[1000, .nan, 1000, 100, 1000, 100, 1000, 100, 1000, 100, 1000, 100]"
INF_Q = "[1000, 100, 1000, 100, 1000, 100, 1000, 100, 1000, 100, 1000, .inf]"
GOOD_R = "[0.1, 0.1, 0.1, 0.1, 0.1, 0.1]"


def test_simulate_json_has_the_documented_keys() -> None:
    p = run_cli("simulate", "--scenario", "spiral", "--duration", "1", "--json")
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    for key in (
        "scenario",
        "max_error",
        "window",
        "peak_tau",
        "energy",
        "saturated_fraction",
        "diverged",
        "elapsed_s",
    ):
        assert key in out
    assert out["scenario"] == "spiral" and out["window"] == [0.5, 1.0]
    assert set(out["max_error"]) == {"x", "y", "z", "phi", "theta", "psi"}
    assert len(out["peak_tau"]) == 6 and out["diverged"] is False
    assert 0 < out["elapsed_s"] < 60


def test_simulate_human_output_and_overrides() -> None:
    p = run_cli(
        "simulate",
        "--scenario",
        "spiral",
        "--duration",
        "0.5",
        "--saturation",
        "--heading",
        "path",
        "--start",
        "path",
        "--window",
        "0.1:0.4",
    )
    assert p.returncode == 0, p.stderr
    assert "limits on" in p.stdout and "over [0.1, 0.4] s" in p.stdout


def test_gains_file_round_trip(tmp_path: Path) -> None:
    f = tmp_path / "gains.yaml"
    f.write_text(dump_gains(PAPER_GAINS["station"], {"note": "ignored"}))
    a = json.loads(
        run_cli(
            "simulate", "--scenario", "station", "--duration", "0.5", "--json", "--gains", str(f)
        ).stdout
    )
    b = json.loads(
        run_cli("simulate", "--scenario", "station", "--duration", "0.5", "--json").stdout
    )
    assert a["max_error"] == b["max_error"] and a["Q"] == b["Q"]


def test_engine_choice() -> None:
    common = ("simulate", "--scenario", "station-dist", "--duration", "0.5", "--json")
    ref = json.loads(run_cli(*common, "--engine", "reference").stdout)
    fast = json.loads(run_cli(*common).stdout)
    assert ref["engine"] == "reference" and fast["engine"] == "fast"
    for ax, v in ref["max_error"].items():
        assert fast["max_error"][ax] == pytest.approx(v, rel=1e-6)
    assert fast["engine_stats"]["full_solves"] >= 1 and ref["engine_stats"] is None


def test_no_saturation_flag() -> None:
    out = json.loads(
        run_cli(
            "simulate", "--scenario", "station", "--duration", "0.5", "--no-saturation", "--json"
        ).stdout
    )
    assert out["saturation"] is False and out["peak_tau"][0] > 250


def test_plot_and_save(tmp_path: Path) -> None:
    p = run_cli(
        "simulate",
        "--scenario",
        "spiral",
        "--duration",
        "1",
        "--plot",
        str(tmp_path / "figs"),
        "--save",
        str(tmp_path / "run.npz"),
    )
    assert p.returncode == 0, p.stderr
    names = sorted(f.name for f in (tmp_path / "figs").iterdir())
    assert names == [
        "spiral_attitude.png",
        "spiral_forces.png",
        "spiral_moments.png",
        "spiral_path.png",
        "spiral_position.png",
    ]
    for f in (tmp_path / "figs").iterdir():
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 10_000
    with np.load(tmp_path / "run.npz") as data:
        assert data["x"].shape == (101, 12)


def test_reproduce_prints_both_tables() -> None:
    p = run_cli("reproduce", "--duration", "1")
    assert p.returncode == 0, p.stderr
    assert "Table 1." in p.stdout and "Table 2." in p.stdout and "Settings:" in p.stdout
    assert "0.110 (10%)" in p.stdout  # the paper's spiral x error
    data = json.loads(run_cli("reproduce", "--duration", "1", "--json").stdout)
    assert set(data["cases"]) == {"station", "station-dist", "spiral", "spiral-dist"}


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ("Q: [1, 2\nR: [", "malformed YAML"),
        (f"Q: [1, 2, 3]\nR: {GOOD_R}\n", "12 diagonal entries, got 3"),
        (f"Q: {GOOD_Q}\nR: [1, 1, 1]\n", "6 diagonal entries, got 3"),
        (f"Q: {GOOD_Q.replace('1000', '0', 1)}\nR: {GOOD_R}\n", "Q[0] must be positive"),
        (f"Q: {GOOD_Q}\nR: [0.1, -0.1, 0.1, 0.1, 0.1, 0.1]\n", "R[1] must be positive"),
        (f"Q: {NAN_Q}\nR: {GOOD_R}\n", "Q[1] must be finite"),
        (f"Q: {INF_Q}\nR: {GOOD_R}\n", "Q[11] must be finite"),
        (f"Q: {GOOD_Q}\n", "missing key R"),
        ("just a string\n", "expected a mapping"),
    ],
)
def test_bad_gains_file(tmp_path: Path, content: str, needle: str) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text(content)
    assert_one_line_error(run_cli("simulate", "--scenario", "station", "--gains", str(f)), needle)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("simulate", "--scenario", "circle"), "unknown scenario 'circle'"),
        (("simulate", "--scenario", "station", "--gains", "/no/such.yaml"), "no such gains file"),
        (("simulate",), "give --scenario NAME or --mission"),
        (("simulate", "--scenario", "station", "--duration", "abc"), "not a valid float"),
        (("simulate", "--scenario", "station", "--duration", "-5"), "duration"),
        (("simulate", "--scenario", "station", "--duration", "nan"), "duration"),
        (("simulate", "--scenario", "station", "--window", "x"), "T0:T1"),
        (("simulate", "--scenario", "station", "--window", "9:1"), "window"),
        (("simulate", "--scenario", "station", "--vehicle", "sub"), "unknown vehicle"),
        (("simulate", "--scenario", "station", "--heading", "path"), "keeps moving"),
        (("simulate", "--scenario", "station", "--no-saturation", "--saturation"), "exclude"),
        (("frobnicate",), "No such command"),
        (("simulate", "--scenario", "station", "--engine", "turbo"), "'turbo' is not one of"),
        (("reproduce", "--vehicle", "/no/such.toml"), "no such parameter file"),
        (("simulate", "--scenario", "station", "--sensor-noise", "pos=-1"), "sigmas must be >= 0"),
        (("simulate", "--scenario", "station", "--sensor-noise", "depth=1"), "GROUP=VALUE"),
        (("simulate", "--scenario", "station", "--delay", "0.015"), "multiple of dt"),
        (("simulate", "--scenario", "station", "--thruster-lag", "-1"), "thruster_lag must be"),
        (("simulate", "--scenario", "station", "--thruster-lag", "nan"), "finite number"),
        (("simulate", "--scenario", "station", "--thruster-lag", "1,2"), "takes 1 or 6 numbers"),
        (("simulate", "--scenario", "station", "--perturb", "X_foo=2"), "unknown coefficient"),
        (("simulate", "--scenario", "station", "--current", "1,nan,0"), "finite number"),
        (("simulate", "--scenario", "station", "--current", "1,0"), "takes 3 numbers"),
        (("simulate", "--scenario", "station", "--plant", "/no/such.toml"), "no such parameter"),
    ],
)
def test_bad_arguments(args: tuple[str, ...], needle: str) -> None:
    assert_one_line_error(run_cli(*args), needle)


def test_unwritable_save_path(tmp_path: Path) -> None:
    target = tmp_path / "missing-dir" / "run.csv"
    assert_one_line_error(
        run_cli("simulate", "--scenario", "station", "--duration", "0.1", "--save", str(target)),
        "missing-dir",
    )


def test_simulate_in_the_real_loop() -> None:
    args = ("simulate", "--scenario", "station-dist", "--duration", "3", "--json")
    loop = (
        "--sensors",
        "raw",
        "--sensor-noise",
        "pos=0.05",
        "--noise-seed",
        "4",
        "--delay",
        "0.02",
        "--thruster-lag",
        "0.1",
        "--perturb",
        "X_udot=1.2,Y_v=0.7",
        "--current",
        "0.2,0,0",
    )
    ideal, real = run_cli(*args), run_cli(*args, *loop)
    assert ideal.returncode == 0 and real.returncode == 0, real.stderr
    a, b = json.loads(ideal.stdout), json.loads(real.stdout)
    assert b["loop"]["sensor_noise"]["pos"] == 0.05 and b["loop"]["sensor_noise"]["vel"] == 0.005
    assert b["loop"]["delay"] == 0.02 and b["loop"]["perturb"] == {"X_udot": 1.2, "Y_v": 0.7}
    assert b["loop"]["current"] == [0.2, 0.0, 0.0] and a["loop"]["delay"] == 0.0
    assert sum(b["tau_variation"]) > 1.5 * sum(a["tau_variation"])  # the noise chatters
    human = run_cli("simulate", "--scenario", "spiral-path-real", "--duration", "2")
    assert "loop: sensor noise" in human.stdout and "delay 0.02 s" in human.stdout


def test_simulate_the_controller_a_real_vehicle_runs(tmp_path: Path) -> None:
    args = ("simulate", "--scenario", "spiral-path", "--duration", "3", "--json")
    nav = run_cli(*args, "--sensors", "typical", "--estimator", "ekf", "--command", "lead")
    assert nav.returncode == 0, nav.stderr
    s = json.loads(nav.stdout)
    assert s["loop"]["sensors"] == "typical" and s["loop"]["estimator"] == "ekf"
    assert s["loop"]["command"] == "lead" and s["estimation_error"]["pos"]["rms"] > 0
    suite = tmp_path / "slow.toml"
    suite.write_text("[usbl]\nrate = 0.5\n")
    from_file = run_cli(*args, "--sensors", str(suite), "--estimator", "ekf")
    assert from_file.returncode == 0, from_file.stderr
    assert json.loads(from_file.stdout)["loop"]["sensors"] == str(suite)


def test_loop_options_win_over_the_scenario_and_the_gains_file() -> None:
    # spiral-path-nav flies the typical suite, and the exported set's ``filter:`` section
    # switches the EKF on: an option given on the command line still says what is flown.
    tuned = str(Path(__file__).resolve().parents[2] / "docs/tuned/spiral-path-nav-robust.yaml")
    args = ("simulate", "--scenario", "spiral-path-nav", "--duration", "3", "--gains", tuned)
    perfect = run_cli(*args, "--sensors", "none", "--estimator", "none", "--json")
    assert perfect.returncode == 0, perfect.stderr
    s = json.loads(perfect.stdout)
    assert s["loop"]["estimator"] == "none" and s["loop"]["sensors"] == "raw"
    assert s["loop"]["sensor_noise"] == {"pos": 0.0, "vel": 0.0, "ang": 0.0, "rate": 0.0}
    assert s["estimation_error"] is None  # the controller was given the true state
    raw = run_cli(*args, "--sensors", "raw")
    assert raw.returncode == 0, raw.stderr
    # The exported set's command section carries its feedforward share, which the line names.
    line = next(x for x in raw.stdout.splitlines() if x.strip().startswith("loop:"))
    assert line.strip().startswith("loop: estimator ekf; command lead; feedforward 0."), line
    assert "; sensor noise" in line, line
    assert "sensors typical" not in raw.stdout


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (("--estimator", "kalman"), "'kalman' is not one of"),
        (("--command", "smith"), "'smith' is not one of"),
        (("--sensors", "nope.toml"), "no such sensors file"),
        (("--sensors", "perfect"), "sensors"),
        (("--filter-q-lin", "-1"), "filter_q_lin"),
        (("--lead-time", "-0.1"), "lead_time"),
        (("--feedforward", "2"), "feedforward"),
        (("--feedforward", "much"), "--feedforward"),
        (("--solve-period", "-1"), "solve_period"),
        (("--solve-period", "0.015"), "multiple of dt"),
    ],
)
def test_bad_navigation_options_are_one_line(extra: tuple[str, ...], needle: str) -> None:
    proc = run_cli("simulate", "--scenario", "station", "--duration", "1", *extra)
    assert_one_line_error(proc, needle)


@pytest.mark.parametrize(
    "args",
    [
        ("--help",),
        ("simulate", "--scenario", "station", "--duration", "1", "--json"),
        ("frobnicate",),
        ("simulate", "--scenario", "station", "--delay", "0.015"),
        ("tune", "--scenario", "station", "--trials", "0"),
    ],
)
def test_the_console_script_answers_as_main_in_process(args: tuple[str, ...]) -> None:
    # The other CLI tests call ``main`` in the test's process (``run_cli``); the console
    # script in a process of its own gives the same exit code, output and errors.
    real, here = run_cli(*args, process=True), run_cli(*args)
    assert (real.returncode, real.stderr) == (here.returncode, here.stderr)
    if args[-1] == "--json":
        a, b = json.loads(real.stdout), json.loads(here.stdout)
        a.pop("elapsed_s"), b.pop("elapsed_s")
        assert a == b
    else:
        assert real.stdout == here.stdout
