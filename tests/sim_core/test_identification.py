"""A vehicle identified from its own log, end to end through the command line (issue #41):
the excitation plan, the simulator's log of it on a hidden vehicle (the bundled BlueROV2's
water parameters each scaled by a seeded factor in [1/2, 2]), ``identify`` writing a vehicle
file with its covariance; the fit's model against the simulator's plant; bad logs refused in
one line with no file written; the identification table of a vehicle file; robust
conditions drawn from it.

The 95 % coverage over 20 hidden vehicles is measured by ``benchmarks/identify.py`` (5-minute
logs, minutes of work); here one 2-minute log, with bounds any seed meets.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from sim_core import output_error as oe
from sim_core.errors import ParameterFileError
from sim_core.identify import PARAMETERS, parameter_values
from sim_core.vehicle import load_params, params_from_toml, vehicle_toml
from tests.cli.conftest import run_cli
from tests.sim_core.test_identify import excitation_log, hidden_vehicle
from tuner.conditions import ConditionsError, ConditionsSpec, draw


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """The plan, the hidden vehicle's log of it and the fit, made with the CLI."""
    d = tmp_path_factory.mktemp("identify")
    hidden = dataclasses.replace(hidden_vehicle(21), name="hidden21")
    (d / "hidden.toml").write_text(vehicle_toml(hidden), encoding="utf-8")
    r = run_cli("identify", "--plan", "--vehicle", "bluerov2-heavy-box", "--seconds", "120",
                "-o", "plan.yaml", cwd=d)  # fmt: skip
    assert r.returncode == 0, r.stderr
    r = run_cli("simulate", "--mission", "plan.yaml", "--plant", "hidden.toml",
                "--save-log", "log.csv", cwd=d)  # fmt: skip
    assert r.returncode == 0, r.stderr
    r = run_cli("identify", "log.csv", "--vehicle", "bluerov2-heavy-box", "-o", "fitted.toml",
                "--report", "report.json", cwd=d)  # fmt: skip
    assert r.returncode == 0, r.stderr
    return {"dir": d, "hidden": hidden, "stdout": r.stdout}


def test_the_plan_flown_on_a_hidden_vehicle_identifies_it(flown: dict[str, object]) -> None:
    d = flown["dir"]
    assert isinstance(d, Path)
    hidden = flown["hidden"]
    fitted = load_params(d / "fitted.toml")
    report = json.loads((d / "report.json").read_text())
    truth = parameter_values(hidden)  # type: ignore[arg-type]
    z = {p["name"]: (p["value"] - truth[p["name"]]) / p["std_error"] for p in report["parameters"]}
    assert set(z) == set(PARAMETERS)
    # Every parameter within 3 standard errors but at most two (of 22); the 95 % interval's
    # coverage is the benchmark's figure, over 20 vehicles.
    assert sum(abs(v) < 3.0 for v in z.values()) >= 20, z
    # The held-back part reproduced to within twice the noise on every logged channel.
    ratios = [c["held_out_rms_over_noise"] for c in report["channels"]]
    assert all(r is not None and r < 2.0 for r in ratios), ratios
    # The file holds the fitted values, with their covariance.
    got = parameter_values(fitted)
    for p in report["parameters"]:
        assert got[p["name"]] == pytest.approx(p["value"], rel=1e-9, abs=1e-12)
    u = fitted.uncertainty
    assert u is not None and u.names == PARAMETERS
    se = dict(zip(u.names, u.std_errors(), strict=True))
    assert all(se[p["name"]] == pytest.approx(p["std_error"]) for p in report["parameters"])
    assert np.linalg.eigvalsh(u.matrix()).min() > 0
    # The rigid body, thrusters and size are the start's.
    start = load_params("bluerov2-heavy-box")
    assert (fitted.m, fitted.inertia, fitted.tau_max) == (start.m, start.inertia, start.tau_max)
    assert "X_uu" in str(flown["stdout"]) and "held-back part" in str(flown["stdout"])


def test_the_fits_model_is_the_simulators_plant() -> None:
    # The plant of sim_core.vehicle integrated open loop (Earth-frame rates) against the
    # fit's own integration (body frame): the same model, to RK4's error at 0.01 s.
    p = hidden_vehicle(3)
    t, eta, nu, tau = excitation_log(p, 20.0, 3)
    theta = np.array([parameter_values(p)[n] for n in PARAMETERS])
    rigid = np.array([p.m, p.m, p.m, *p.inertia])
    out = np.empty((len(t), 9))
    s0 = np.concatenate([nu[0], eta[0, 3:]])
    oe._run(theta, rigid, np.ascontiguousarray(tau), 0.01, 0, len(t), s0, out)
    assert np.abs(out[:, 3:] - nu).max() < 1e-6
    assert np.abs(out[:, :3] - eta[:, 3:]).max() < 1e-6
    assert np.abs(nu).max() > 0.05  # it moved


def _log_lines(flown: dict[str, object]) -> list[str]:
    d = flown["dir"]
    assert isinstance(d, Path)
    return (d / "log.csv").read_text().splitlines()


def _cells(lines: list[str], column: str, fn: object) -> list[str]:
    head = lines[0].split(",")
    j = head.index(column)
    out = [lines[0]]
    for i, line in enumerate(lines[1:]):
        c = line.split(",")
        c[j] = fn(i, c[j])  # type: ignore[operator]
        out.append(",".join(c))
    return out


def _bad_logs(lines: list[str]) -> list[tuple[str, list[str], list[str]]]:
    """(case, log lines, identify's extra options) for each kind of bad input."""
    head = lines[0].split(",")
    swapped = list(lines)
    swapped[100], swapped[101] = lines[101], lines[100]
    no_x = [",".join(c for k, c in enumerate(r.split(",")) if head[k] != "X") for r in lines]
    return [
        ("not finite", _cells(lines, "u", lambda i, c: "nan" if i == 500 else c), []),
        ("a gap", lines[:2000] + lines[2050:], []),
        ("time must increase", swapped, []),
        ("too short", lines[:1001], []),
        ("missing column 'X'", no_x, []),
        ("unknown column 'surge'", [lines[0].replace(",u,", ",surge,"), *lines[1:]], []),
        ("degrees", _cells(lines, "phi", lambda i, c: f"{float(c) * 57.3 + 20:g}"), []),
        ("sway not excited", _cells(lines, "v", lambda i, c: c and "0.0"), []),
        ("did not converge in 2 evaluations", lines, ["--max-evaluations", "2"]),
    ]


def test_bad_logs_are_refused_in_one_line_and_write_nothing(
    flown: dict[str, object], tmp_path: Path
) -> None:
    lines = _log_lines(flown)
    for case, bad, extra in _bad_logs(lines):
        (tmp_path / "bad.csv").write_text("\n".join(bad) + "\n")
        r = run_cli("identify", "bad.csv", "--vehicle", "bluerov2-heavy-box", "-o", "out.toml",
                    *extra, cwd=tmp_path)  # fmt: skip
        assert r.returncode != 0, case
        err = r.stderr.strip()
        assert case in err and "\n" not in err and "Traceback" not in err, (case, err)
        assert not (tmp_path / "out.toml").exists(), case
    # A log of commands for a start that flies thrusters: the actuator model is the box's.
    head, _, rest = "\n".join(lines).partition("\n")
    cmd = [c + "_cmd" if c in ("X", "Y", "Z", "K", "M", "N") else c for c in head.split(",")]
    (tmp_path / "cmd.csv").write_text(",".join(cmd) + "\n" + rest + "\n")
    r = run_cli("identify", "cmd.csv", "--vehicle", "bluerov2-heavy", "--delay", "0.02",
                "--thruster-lag", "0.1", "-o", "out.toml", cwd=tmp_path)  # fmt: skip
    err = r.stderr.strip()
    assert r.returncode != 0 and "flies thrusters" in err and "\n" not in err, err
    assert not (tmp_path / "out.toml").exists()
    r = run_cli("identify", "nowhere.csv", "--vehicle", "bluerov2-heavy-box", "-o", "o.toml",
                cwd=tmp_path)  # fmt: skip
    assert r.returncode != 0 and "no such log file" in r.stderr
    r = run_cli("identify", "x.csv", "--vehicle", "bluerov2-heavy-box", "-o", "o.toml", "--fit",
                "X_u,Q_zz", cwd=tmp_path)  # fmt: skip
    assert r.returncode != 0 and "--fit: unknown 'Q_zz'" in r.stderr


#: A fit of some parameters (on half the log: the other half held back).
SOME = ["--vehicle", "bluerov2-heavy-box", "--fit", "linear_damping,W_minus_B", "--hold-out", "0.5"]


@pytest.fixture(scope="module")
def some_fit(flown: dict[str, object]) -> tuple[dict[str, Any], Path]:
    """``SOME`` fitted to the flown log (its report, and the folder holding f.toml)."""
    d = flown["dir"]
    assert isinstance(d, Path)
    r = run_cli("identify", "log.csv", "-o", "f.toml", *SOME, "--json", cwd=d)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout), d


def test_a_fit_of_some_parameters_keeps_the_others(
    some_fit: tuple[dict[str, Any], Path],
) -> None:
    report, tmp_path = some_fit
    assert report["held_out_seconds"] == pytest.approx(0.5 * 120.0, abs=0.1)
    names = [p["name"] for p in report["parameters"]]
    assert names == ["X_u", "Y_v", "Z_w", "K_p", "M_q", "N_r", "W_minus_B"]
    fitted, start = load_params(tmp_path / "f.toml"), load_params("bluerov2-heavy-box")
    assert fitted.added_mass == start.added_mass
    assert fitted.quadratic_damping == start.quadratic_damping
    assert fitted.uncertainty is not None and list(fitted.uncertainty.names) == names


def _identified_text(names: list[str], cov: list[list[float]]) -> str:
    base = vehicle_toml(load_params("bluerov2-heavy-box"))
    rows = ", ".join("[" + ", ".join(str(v) for v in r) + "]" for r in cov)
    return base + f"\n[identification]\nparameters = {names!r}\ncovariance = [{rows}]\n".replace(
        "'", '"'
    )


def test_a_vehicle_file_carries_its_identification() -> None:
    p = params_from_toml(_identified_text(["X_u", "Z_w"], [[4.0, 1.0], [1.0, 9.0]]))
    assert p.uncertainty is not None and p.uncertainty.std_errors() == (2.0, 3.0)
    again = params_from_toml(vehicle_toml(p))
    assert again == dataclasses.replace(p, source=again.source)
    for names, cov, needle in (
        (["X_u", "Q"], [[1.0, 0.0], [0.0, 1.0]], "parameters must be distinct names"),
        (["X_u"], [[1.0, 0.0]], "covariance must be a 1 x 1 matrix"),
        (["X_u", "Z_w"], [[1.0, 2.0], [0.0, 1.0]], "must be symmetric"),
        (["X_u", "Z_w"], [[1.0, 2.0], [2.0, 1.0]], "positive semi-definite"),
    ):
        with pytest.raises(ParameterFileError) as err:
            params_from_toml(_identified_text(names, cov))
        assert needle in str(err.value) and "\n" not in str(err.value)


def test_robust_conditions_draw_plants_from_the_identification() -> None:
    base = load_params("bluerov2-heavy-box")
    cov = np.diag([0.5**2, 1.5**2, 0.02**2])
    p = params_from_toml(
        _identified_text(["X_u", "Z_w", "W_minus_B"], cov.tolist()).replace(
            'name = "bluerov2-heavy-box"', 'name = "fitted"'
        )
    )
    spec = ConditionsSpec(k=256, plants="identified", ranges={"inertia": 0.1, "damping": 0.3})
    a, b = draw(spec, 5, vehicle=p), draw(spec, 5, vehicle=p)
    assert a == b  # the same seed, the same plants
    f = {name: np.array([dict(c.perturb)[name] for c in a]) for name in ("X_u", "Z_w", "Ix")}
    # Each factor's spread is its standard error over its value (a range no longer applies to
    # a coefficient the log identified; the inertia, given, keeps its range).
    assert np.std(f["X_u"]) == pytest.approx(0.5 / abs(base.linear_damping[0]), rel=0.15)
    assert np.std(f["Z_w"]) == pytest.approx(1.5 / abs(base.linear_damping[2]), rel=0.15)
    assert np.abs(f["Ix"] - 1).max() <= 0.1 and np.std(f["Ix"]) > 0.03
    buoy = np.array([dict(c.perturb)["buoyancy"] for c in a]) * base.buoyancy
    assert np.std(buoy) == pytest.approx(0.02, rel=0.15)  # W - B's standard error, in N
    twice = draw(spec.model_copy(update={"covariance_scale": 2.0}), 5, vehicle=p)
    f2 = np.array([dict(c.perturb)["X_u"] for c in twice])
    assert np.std(f2) == pytest.approx(2 * np.std(f["X_u"]), rel=0.15)
    with pytest.raises(ConditionsError, match="no \\[identification\\] table"):
        draw(spec, 5, vehicle=base)


def test_a_parameter_fitted_at_zero_is_drawn_without_building_an_impossible_plant() -> None:
    # The bundled BlueROV2's Y_v is 0 and a fit leaves it at its bound with a standard error:
    # half the draws of Y_v are positive (energy-injecting) values. They must not stop the
    # draw (found flying benchmarks/identify_e2e.py): Y_v, within 2 SE of 0, gets no
    # multiplier, and the other parameters are drawn as before.
    cov = np.diag([0.004**2, 0.5**2, 0.02**2])
    p = params_from_toml(_identified_text(["Y_v", "X_u", "W_minus_B"], cov.tolist()))
    assert p.linear_damping[1] == 0.0
    conds = draw(ConditionsSpec(k=64, plants="identified", ranges={}), 3, vehicle=p)
    factors = [dict(c.perturb) for c in conds]
    assert all("Y_v" not in f and "X_u" in f and "buoyancy" in f for f in factors)
    assert len({f["X_u"] for f in factors}) == 64


def test_a_log_of_commands_with_the_loops_actuator_model_fits_as_the_log_of_the_wrench(
    flown: dict[str, object], some_fit: tuple[dict[str, Any], Path], tmp_path: Path
) -> None:
    from sim_core.idlog import Actuators, read_log
    from sim_core.mission import load_mission
    from sim_core.simulate import simulate

    d = flown["dir"]
    assert isinstance(d, Path)
    # The plan's loop: a 0.02 s delay, a 0.1 s lag, the thrust limits. Its commands through
    # that model are the wrench the plant was given (the engines' own command path).
    sc = load_mission(str(d / "plan.yaml")).with_overrides(plant=str(d / "hidden.toml"))
    run = simulate(sc)
    model = Actuators(delay=0.02, lag=(0.1,) * 6)
    start = load_params("bluerov2-heavy-box")
    assert np.abs(model.applied(run.tau_cmd, sc.dt, start.tau_max) - run.tau).max() < 1e-9
    assert np.abs(Actuators().applied(run.tau_cmd, sc.dt, start.tau_max) - run.tau).max() > 1.0
    # Through the files: the same flight logged with its commands only, fitted with the
    # model, gives the applied log's fit (to the CSV's 10 digits).
    r = run_cli("simulate", "--mission", str(d / "plan.yaml"), "--plant", str(d / "hidden.toml"),
                "--save-log", "cmd.csv", "--log-wrench", "commands", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    log = read_log(tmp_path / "cmd.csv")
    assert log.commands is not None and not log.has_wrench
    fit = [*SOME, "--json"]
    b = run_cli("identify", "cmd.csv", "-o", "b.toml", *fit, "--delay", "0.02",
                "--thruster-lag", "0.1", cwd=tmp_path)  # fmt: skip
    assert b.returncode == 0, b.stderr
    va = [p["value"] for p in some_fit[0]["parameters"]]
    vb = [p["value"] for p in json.loads(b.stdout)["parameters"]]
    assert vb == pytest.approx(va, rel=1e-5, abs=1e-7)
    # A log of commands needs the model, a log of the wrench refuses one, and the model's
    # values are the loop settings' (one line each, nothing written).
    for log_file, extra, needle in (
        ("cmd.csv", [], "give the actuator model"),
        (str(d / "log.csv"), ["--thruster-lag", "0.1"], "for a log of commands only"),
        ("cmd.csv", ["--delay", "0.015"], "not a whole number of the log's steps"),
        ("cmd.csv", ["--thruster-lag", "20"], "thruster_lag must be between 0 and 10"),
        ("cmd.csv", ["--thruster-lag", "0.1,0.1"], "--thruster-lag takes 1 or 6 numbers"),
    ):
        r = run_cli("identify", log_file, "-o", "c.toml", *fit, *extra, cwd=tmp_path)
        err = r.stderr.strip()
        assert r.returncode != 0 and needle in err and "\n" not in err, (extra, err)
        assert not (tmp_path / "c.toml").exists()


def test_a_plan_for_a_vehicle_with_thrusters_flies_them_and_identifies(tmp_path: Path) -> None:
    """``identify --plan`` on a vehicle with thrusters: the plan flies them (scale, each
    thruster's own lag), sized to the box they give in any mix of axes; its log holds the
    wrench they gave, which fits a start with thrusters."""
    r = run_cli("identify", "--plan", "--vehicle", "bluerov2-heavy", "--seconds", "60",
                "-o", "plan.yaml", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    loop = yaml.safe_load((tmp_path / "plan.yaml").read_text())["loop"]
    assert loop["allocation"] == "scale" and "thruster_lag" not in loop
    r = run_cli("simulate", "--mission", "plan.yaml", "--save-log", "log.csv", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = run_cli("identify", "log.csv", "--vehicle", "bluerov2-heavy", "--fit", "linear_damping",
                "--hold-out", "0.5", "-o", "fit.toml", "--json", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    fitted = load_params(tmp_path / "fit.toml")
    assert fitted.thrusters == load_params("bluerov2-heavy").thrusters
    ratios = [c["held_out_rms_over_noise"] for c in json.loads(r.stdout)["channels"]]
    assert all(x is not None and x < 2.0 for x in ratios), ratios
