"""The model's feedforward along the reference (the ``feedforward`` loop setting).

The paper's tracking terms (K_z z + K_d B d6, eqs. 24-25) hold a set point; on a moving
reference the vehicle lags behind. With a share s of the feedforward the law is
``(1 - s) u_paper + s (K (x - z) + tau_ff)``, tau_ff the controller's model's inverse
dynamics along the reference. What must hold: the two engines' tables of tau_ff (the body
frame in Python, the SDC form compiled) agree; with the model exact and nothing else in the
loop, the vehicle flies the reference; both engines and the lanes agree at any share; s = 0
is the paper's law; bad shares are one-line errors.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sim_core import ScenarioError, Vehicle, get_scenario, simulate
from sim_core.engines._packing import vehicle_vector
from sim_core.engines._stages import feedforward_table
from sim_core.mission import load_mission
from tests.sim_core.agreement import assert_engines_and_lanes_agree
from tuner.candidate import Candidate, candidate_of, get_group

EXAMPLE = str(Path(__file__).parents[2] / "examples" / "bluerov2-survey.yaml")


def _tables(sc_name: str | None = None, mission: str | None = None) -> tuple[np.ndarray, ...]:
    sc = get_scenario(sc_name) if sc_name else load_mission(mission or EXAMPLE)
    vehicle = Vehicle.load(sc.vehicle)
    z = sc.reference_trajectory(np.arange(sc.n_steps + 1) * sc.dt)
    python = sc.feedforward_trajectory(vehicle, z)
    compiled = np.empty_like(python)
    feedforward_table(z, sc.reference_acceleration(z), vehicle_vector(vehicle), compiled)
    return python, compiled


@pytest.mark.parametrize(("name", "mission"), [("spiral-path", None), (None, EXAMPLE)])
def test_the_engines_tables_of_the_feedforward_agree(name: str | None, mission: str | None) -> None:
    # Two derivations of one force: M nu_d' + C nu_d + D nu_d + g in the body frame, and
    # B_v^-1 (eta_ddot - A_eta eta_dot) + g from the SDC form: on the helix with its heading
    # along the path, and on the BlueROV2 survey's lawnmower (turns and straights).
    python, compiled = _tables(name, mission)
    scale = float(np.max(np.abs(python)))
    assert scale > 1.0  # the model needs a force to stay on the reference (not all zeros)
    np.testing.assert_allclose(compiled, python, rtol=0, atol=1e-9 * scale)


def test_with_the_model_exact_the_vehicle_flies_the_reference() -> None:
    # The ideal loop (the plant is the model, no sensors, delay, lag or disturbance), started
    # on the spiral: the feedforward keeps the vehicle on it (2e-10 m measured: the
    # differences of the reference's rates and the hold of the force over a step are all it
    # leaves); the paper's law, the same gains, is 0.15 m off.
    sc = get_scenario("spiral-path", duration=30.0).with_overrides(
        start="path", disturbance=False, window=(0.0, 30.0)
    )
    paper = simulate(sc).summary()["max_error"]
    ff = simulate(sc.with_overrides(feedforward=1.0)).summary()["max_error"]
    err = [max(e[k] for k in "xyz") for e in (paper, ff)]
    assert err[0] > 0.05, err
    assert err[1] < 1e-6, err


@pytest.mark.parametrize(
    ("share", "known"), [(0.5, False), (1.0, False), (1.0, True), (0.25, True)]
)
def test_both_engines_and_the_lanes_agree_at_any_share(share: float, known: bool) -> None:
    sc = get_scenario("spiral-path-nav", duration=6.0).with_overrides(
        feedforward=share, disturbance_known=known
    )
    assert_engines_and_lanes_agree(sc)


def test_a_share_of_zero_is_the_paper_s_law_and_a_share_changes_the_run() -> None:
    sc = get_scenario("spiral-path-nav", duration=3.0)
    base = simulate(sc)
    zero = simulate(sc.with_overrides(feedforward=0.0))
    assert np.array_equal(base.x, zero.x) and np.array_equal(base.tau_cmd, zero.tau_cmd)
    half = simulate(sc.with_overrides(feedforward=0.5))
    assert not np.array_equal(base.tau_cmd, half.tau_cmd)
    assert sc.loop_summary()["feedforward"] == 0.0


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("inf")])
def test_a_share_out_of_0_to_1_is_one_line(bad: float) -> None:
    with pytest.raises(ScenarioError) as err:
        get_scenario("station", feedforward=bad)
    assert "feedforward must be between 0 and 1" in str(err.value)
    assert "\n" not in str(err.value)


def test_the_command_group_tunes_the_share_and_old_files_read_as_the_paper_s_law() -> None:
    group = get_group("command")
    entry = {e.name: e for e in group.entries}["feedforward"]
    assert (entry.low, entry.high, entry.default, entry.log) == (0.0, 1.0, 0.0, False)
    sc = get_scenario("spiral-path-nav")
    old = candidate_of(
        {"Q": list(sc.paper_gains.q), "R": list(sc.paper_gains.r), "command": {"lead_time": 0.1}}
    )
    assert old.groups["command"]["feedforward"] == 0.0
    assert old.adjust(sc).feedforward == 0.0
    new = Candidate(sc.paper_gains, {"command": {"lead_time": 0.05, "feedforward": 0.8}})
    flown = new.adjust(sc)
    assert (flown.command, flown.lead_time, flown.feedforward) == ("lead", 0.05, 0.8)
