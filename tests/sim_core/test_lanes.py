"""Lockstep lanes: a candidate's conditions run together give each condition its own run.

The lanes share one Schur form and vectorized Lyapunov solves, so their iterations differ
from a lone run's; every condition's trajectory must still be the reference engine's to the
engines' bound, and what ends one lane (divergence, a stiff closed loop) must not touch
the others.
"""

from __future__ import annotations

import numpy as np
import pytest

from sim_core import Gains, Vehicle, get_scenario, simulate
from sim_core.engines import _lanes
from sim_core.engines.fast import run_fast_lanes
from sim_core.scenarios import Scenario
from sim_core.simulate import simulate_conditions
from tuner.conditions import ConditionsSpec, draw

STATE_TOL = 1e-6  # m and rad: the engines' bound

#: A candidate that is stiff under some conditions of ``station-real`` (found by a robust
#: test study: one condition needed a full solve at a third of its steps when the lanes
#: had no Newton steps of their own).
STIFF = Gains(
    (
        2147627.8468768927,
        167646247.57559207,
        1739061.4656223306,
        324836967.59414893,
        85205402.58345193,
        421410824.5057171,
        3939554735.603361,
        1289757.0997998521,
        6036747.479545873,
        13376.034245027591,
        305000000.0,
        9000000.0,
    ),
    (
        4.444831863463388,
        0.08909620507404122,
        1903.8037906594022,
        4.410814280218454,
        30.578073095583324,
        5.976949637095122,
    ),
)


def _variants(name: str, k: int, duration: float, seed: int = 0) -> list[Scenario]:
    sc = get_scenario(name, duration=duration)
    return [sc.with_overrides(**c.overrides()) for c in draw(ConditionsSpec(k=k), seed=seed)]


def _max_diff(a: np.ndarray, b: np.ndarray) -> float:
    m = min(len(a), len(b))
    return float(np.max(np.abs(a[:m] - b[:m])))


@pytest.mark.parametrize(
    "name", ["spiral-path-real", "station-real", "spiral-path-nav", "station-nav"]
)
def test_each_lane_is_its_condition_s_run(name: str) -> None:
    variants = _variants(name, 5, duration=8.0)  # fewer than a group: padded lanes
    gains = variants[0].paper_gains
    lanes = simulate_conditions(variants, gains)
    assert len(lanes) == 5
    for v, res in zip(variants, lanes, strict=True):
        ref = simulate(v, gains, engine="reference")
        alone = simulate(v, gains)
        assert not res.diverged and not ref.diverged
        assert _max_diff(res.x, ref.x) <= STATE_TOL
        assert _max_diff(res.x, alone.x) <= STATE_TOL
        assert res.metrics.max_error == pytest.approx(alone.metrics.max_error, abs=1e-6)
        assert res.engine_stats is not None and res.engine_stats["group_lanes"] == 5
        assert res.engine_stats["steps"] == v.n_steps  # every step solved in the kernel


@pytest.mark.parametrize(
    ("n", "groups"),
    [
        (1, [(1, 8)]),
        (8, [(8, 8)]),
        (9, [(9, 16)]),
        (16, [(16, 16)]),
        (19, [(16, 16), (3, 8)]),
        (24, [(16, 16), (8, 8)]),
        (25, [(16, 16), (9, 16)]),
        (40, [(16, 16), (16, 16), (8, 8)]),
    ],
)
def test_conditions_are_split_into_wide_groups_then_one_narrow(
    n: int, groups: list[tuple[int, int]]
) -> None:
    assert _lanes.group_sizes(n) == groups
    assert sum(used for used, _ in groups) == n


def test_more_conditions_than_lanes_run_as_groups_in_order() -> None:
    n = _lanes.WIDE + 3  # a wide group, then a narrow one of 3
    variants = _variants("spiral-path-real", n, duration=3.0)
    gains = variants[0].paper_gains
    lanes = simulate_conditions(variants, gains)
    assert [r.scenario for r in lanes] == variants
    sizes = [r.engine_stats["group_lanes"] for r in lanes if r.engine_stats]
    assert sizes == [_lanes.WIDE] * _lanes.WIDE + [3] * 3
    for v, res in zip(variants, lanes, strict=True):
        assert _max_diff(res.x, simulate(v, gains).x) <= STATE_TOL


def test_a_lane_that_diverges_ends_alone() -> None:
    variants = _variants("spiral-path-real", 4, duration=10.0)
    # A current of 3 m/s sweeps the vehicle off its path: past the divergence bound.
    variants[2] = variants[2].with_overrides(current=(3.0, 0.0, 0.0), divergence_bound=1.0)
    # ... so the others need the same bound to share a group.
    variants = [v.with_overrides(divergence_bound=1.0) for v in variants]
    gains = variants[0].paper_gains
    lanes = simulate_conditions(variants, gains)
    lone = [simulate(v, gains) for v in variants]
    assert lanes[2].diverged and lone[2].diverged
    assert lanes[2].t_diverged == lone[2].t_diverged
    assert lanes[2].reason == lone[2].reason and "exceeds the bound" in str(lanes[2].reason)
    for i in (0, 1, 3):
        assert not lanes[i].diverged
        assert _max_diff(lanes[i].x, lone[i].x) <= STATE_TOL


def test_a_stiff_lane_finishes_with_its_own_newton_steps() -> None:
    variants = _variants("station-real", 4, duration=3.0)
    # With no limit, every lane is solved (the shared chord, then Newton steps of its own)
    # and is the reference engine's run.
    lanes = simulate_conditions(variants, STIFF)
    stats = lanes[0].engine_stats
    assert stats is not None and stats["group_own_newton"] > 0  # the path was taken
    for a, v in zip(lanes, variants, strict=True):
        assert not a.diverged
        assert _max_diff(a.x, simulate(v, STIFF, engine="reference").x) <= STATE_TOL
    # With the tuner's limit, such a lane ends as too stiff, as a lone run does (a step it
    # had to finish alone counts as one the scalar engine hands back), and alone.
    limited = simulate_conditions(variants, STIFF, max_fallbacks=20)
    lone = [simulate(v, STIFF, max_fallbacks=20) for v in variants]
    assert any(r.diverged for r in lone)
    for a, b in zip(limited, lone, strict=True):
        if a.diverged:
            assert "too stiff" in str(a.reason) and a.t_diverged is not None
        assert a.diverged or b.diverged or _max_diff(a.x, b.x) <= STATE_TOL


def test_lanes_must_share_what_a_condition_does_not_vary() -> None:
    variants = _variants("station-real", 2, duration=1.0)
    other = variants[1].with_overrides(delay=0.05)
    veh = Vehicle.load(variants[0].vehicle)
    z = variants[0].reference_trajectory(np.arange(variants[0].n_steps + 1) * 0.01)
    with pytest.raises(ValueError, match="lockstep lanes must share delay"):
        run_fast_lanes([variants[0], other], variants[0].paper_gains, veh, z)
    # The shared settings are the loop settings' rows a condition does not vary.
    from sim_core.engines.fast import _SHARED
    from sim_core.loop_settings import LOOP_SETTINGS

    for s in LOOP_SETTINGS:
        assert (s.attr in _SHARED) == (not s.per_condition), s.name
    assert {s.name for s in LOOP_SETTINGS if s.per_condition} == {
        "sensor_noise", "sensor_bias", "noise_seed", "plant", "perturb", "current"
    }  # fmt: skip
    assert run_fast_lanes([], variants[0].paper_gains, veh, z) == []


def test_the_reference_engine_runs_the_conditions_one_by_one() -> None:
    variants = _variants("station-real", 2, duration=1.0)
    gains = variants[0].paper_gains
    got = simulate_conditions(variants, gains, engine="reference")
    for v, res in zip(variants, got, strict=True):
        assert np.array_equal(res.x, simulate(v, gains, engine="reference").x)


def test_pausing_at_checkpoints_changes_no_lane_and_shows_the_runs_so_far() -> None:
    n = _lanes.WIDE + 2
    variants = _variants("spiral-path-real", n, duration=2.0)  # a wide group, then 2
    gains = variants[0].paper_gains
    plain = simulate_conditions(variants, gains)
    seen: list[tuple[float, list[int]]] = []

    def look(t: float, runs: list) -> bool:
        seen.append((t, [r.t.shape[0] for r in runs]))
        assert all(not r.diverged and not r.stopped for r in runs)
        return True

    paused = simulate_conditions(variants, gains, checkpoints=(0.5, 1.5), on_checkpoint=look)
    # Each group pauses at each checkpoint with its own conditions' steps 0 .. k - 1.
    w = _lanes.WIDE
    assert seen == [(0.5, [50] * w), (1.5, [150] * w), (0.5, [50] * 2), (1.5, [150] * 2)]
    for a, b in zip(plain, paused, strict=True):  # the pauses change nothing, bit for bit
        assert np.array_equal(a.x, b.x) and np.array_equal(a.tau_cmd, b.tau_cmd)
        assert not b.stopped


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_a_false_answer_stops_the_group_and_the_groups_after_it(engine: str) -> None:
    variants = _variants("station-real", _lanes.WIDE + 2, duration=1.0)
    gains = variants[0].paper_gains
    whole = simulate_conditions(variants, gains, engine=engine)
    got = simulate_conditions(
        variants, gains, engine=engine, checkpoints=(0.4,), on_checkpoint=lambda t, r: False
    )
    assert len(got) == _lanes.WIDE  # the second group never ran
    for a, b in zip(got, whole, strict=False):
        assert a.stopped and not a.diverged and a.t.shape[0] == 40
        assert np.array_equal(a.x, b.x[:40])  # the same run up to the stop


def test_halting_on_a_failure_stops_the_others_at_the_same_step() -> None:
    variants = _variants("spiral-path-real", _lanes.WIDE + 2, duration=10.0)
    # As above: a 3 m/s current sweeps condition 2 past the bound.
    variants[2] = variants[2].with_overrides(current=(3.0, 0.0, 0.0))
    variants = [v.with_overrides(divergence_bound=1.0) for v in variants]
    gains = variants[0].paper_gains
    whole = simulate_conditions(variants, gains)
    assert whole[2].diverged and not any(r.diverged for i, r in enumerate(whole) if i != 2)
    halted = simulate_conditions(variants, gains, halt_on_failure=True)
    assert len(halted) == _lanes.WIDE  # the group after the failure is not flown
    assert halted[2].diverged and halted[2].t_diverged == whole[2].t_diverged
    n2 = halted[2].t.shape[0]
    for i, r in enumerate(halted):
        if i != 2:
            # Stopped at the step after the failure, on the same trajectory as before it.
            assert r.stopped and not r.diverged and r.t.shape[0] == n2 + 1
            assert np.array_equal(r.x, whole[i].x[: r.t.shape[0]])


def test_a_lane_far_from_its_group_is_not_judged_too_stiff() -> None:
    # The paper's gains on condition 9 of station-real's default draw, in the group a robust
    # trial flew it in: the shared Schur form contracts slowly for that lane, and one Newton
    # step of its own finishes it at about 1 step in 50. Counted as hard steps, those ended
    # the paper's own trial as "too stiff" at 4.3 s, a run that alone needs no hand-back.
    variants = _variants("station-real", 16, duration=6.0)
    group = [variants[i] for i in (9, 0, 6, 13, 14, 11, 2, 10)]
    runs = simulate_conditions(group, group[0].paper_gains, max_fallbacks=100)
    assert not any(r.diverged for r in runs)
    stats = runs[0].engine_stats
    assert stats is not None and stats["group_own_newton"] > 0  # the path was taken
