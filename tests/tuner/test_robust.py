"""Robust tuning: conditions drawn once and kept, aggregation, pruning over conditions, and
certification with its bound."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import optuna
import pytest
from optuna.trial import TrialState
from scipy import stats

from sim_core import Gains, get_scenario
from tuner import storage as st
from tuner.certify import (
    CertifyError,
    certify,
    conditions_needed,
    parse_spec,
    violation_bound,
)
from tuner.conditions import ConditionsSpec, aggregate, draw
from tuner.objective import CONDITION_CHECKPOINT, SdreObjective
from tuner.study import StudySpec, TunerError, open_tuning, run_tuning, stored_conditions

optuna.logging.set_verbosity(optuna.logging.ERROR)


def _spec(**kw: object) -> StudySpec:
    base: dict[str, object] = {
        "name": "robust",
        "scenarios": ["station-real"],
        "sampler": "random",
        "n_trials": 3,
        "seed": 5,
        "duration": 4.0,
        "pruner": "none",
        "conditions": {"k": 4},
    }
    return StudySpec.parse(base | kw)


def test_aggregation_on_known_values() -> None:
    v = [float(i) for i in range(1, 11)]  # 1 .. 10, larger is worse
    assert aggregate(v, "mean") == 5.5
    assert aggregate(v, "worst") == 10.0
    assert aggregate(v, "cvar", 0.2) == 9.5  # the mean of the worst 2 of 10
    assert aggregate(v, "cvar", 0.05) == 10.0  # at least one value
    assert aggregate(v, "cvar", 1.0) == 5.5  # alpha = 1 is the mean
    assert math.isclose(aggregate(v, "cvar", 0.25), (10 + 9 + 8) / 3)  # ceil(2.5) = 3
    with pytest.raises(ValueError):
        aggregate([], "mean")


def test_draws_are_reproducible_and_in_range() -> None:
    spec = ConditionsSpec(k=50, ranges={"added_mass": 0.2, "buoyancy": 0.01}, current=[0.3, 0, 0])
    a, b = draw(spec, 7), draw(spec, 7)
    assert a == b and draw(spec, 8) != a and len(a) == 50
    for c in a:
        f = dict(c.perturb)
        assert set(f) == {"X_udot", "Y_vdot", "Z_wdot", "K_pdot", "M_qdot", "N_rdot", "buoyancy"}
        assert all(0.8 <= f[n] <= 1.2 for n in f if n != "buoyancy")
        assert 0.99 <= f["buoyancy"] <= 1.01
        assert -0.3 <= c.current[0] <= 0.3 and c.current[1:] == (0.0, 0.0)
    assert len({c.noise_seed for c in a}) == 50


def test_conditions_are_the_same_across_trials_and_a_resume(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'r.db'}"
    tuning = open_tuning(_spec(), url)
    run_tuning(tuning)
    stored = stored_conditions(tuning.study._storage, "robust")
    assert stored is not None and len(stored) == 4 and stored == tuning.objective.conditions
    for t in tuning.study.get_trials(states=(TrialState.COMPLETE,)):
        m = t.user_attrs[st.METRICS]["station-real"]
        assert len(m["conditions"]) == 4 and 0 <= m["worst_condition"] < 4
        assert m["aggregate"]["kind"] == "cvar"
    again = open_tuning(_spec(n_trials=5), url)  # a resume, extending the budget
    assert again.objective.conditions == stored
    run_tuning(again)
    assert len(again.study.get_trials()) == 5
    # Same study seed, same draw: a new study with that seed sees the same conditions.
    other = open_tuning(_spec(name="robust-2"), url)
    assert other.objective.conditions == stored


def test_a_robust_value_aggregates_per_condition_terms(tmp_path: Path) -> None:
    tuning = open_tuning(
        _spec(conditions={"k": 4, "aggregate": "worst"}), f"sqlite:///{tmp_path / 'w.db'}"
    )
    run_tuning(tuning)
    done = tuning.study.get_trials(states=(TrialState.COMPLETE,))
    assert done  # the paper's trial at least
    t = done[-1]
    per = [c["value"] for c in t.user_attrs[st.METRICS]["station-real"]["conditions"]]
    # The worst-case scalar of aggregated terms is at least every condition's own value.
    assert t.value is not None and t.value >= max(per) - 1e-12


def test_wilcoxon_prunes_a_clearly_worse_candidate_early_and_never_the_paper(
    tmp_path: Path,
) -> None:
    url = f"sqlite:///{tmp_path / 'p.db'}"
    spec = _spec(
        scenarios=["spiral-path-real"], pruner="wilcoxon", conditions={"k": 16}, n_trials=4
    )
    tuning = open_tuning(spec, url)
    run_tuning(tuning, n_jobs=1)  # the paper's trial first, then random candidates
    paper = tuning.study.trials[0]
    # Each condition reports at its group's pause (steps 16-31) and at its end (0-15).
    assert paper.state == TrialState.COMPLETE and sorted(paper.intermediate_values) == list(
        range(32)
    )
    base = get_scenario("spiral-path-real").paper_gains
    awful = Gains(tuple(q * 1e-4 for q in base.q), base.r)  # far softer: 6x the error
    tuning.study.enqueue_trial(tuning.space.params_for(awful))
    # And the paper's gains once more, after better candidates may exist: never pruned.
    tuning.study.enqueue_trial(tuning.space.params_for(base), user_attrs={st.PAPER: True})
    tuning.study.optimize(tuning.objective_fn, n_trials=2)
    bad, again = tuning.study.trials[-2], tuning.study.trials[-1]
    # Pruned after its first group of 8, the second never flown (a soft candidate is not
    # worse yet at the group's pause: its error grows later; the next test covers the pause).
    assert bad.state == TrialState.PRUNED
    assert len([step for step in bad.intermediate_values if step < 16]) <= 8
    assert bad.user_attrs[st.CONDITION_RUNS] <= 8.0
    assert again.state == TrialState.COMPLETE and len(again.intermediate_values) == 32
    assert again.user_attrs[st.CONDITION_RUNS] == pytest.approx(16.0)


def test_a_robust_trial_pauses_each_group_for_the_pruner_and_stops_there() -> None:
    sc = get_scenario("spiral-path-real", duration=8.0)
    conds = draw(ConditionsSpec(k=10), seed=5)  # a group of 8, then one of 2
    obj = SdreObjective([sc], conditions=conds)
    seen: list[int] = []

    def listen(value: float, step: int) -> bool:
        seen.append(step)
        return False

    ev = obj.evaluate(sc.paper_gains, listen, order=list(range(10)))
    assert ev.values is not None and not ev.pruned and ev.condition_runs == pytest.approx(10.0)
    # Group by group: its conditions at the pause (steps K + c), then at their ends (c).
    assert seen == [*range(10, 18), *range(8), 18, 19, 8, 9]

    def stop_at_pause(value: float, step: int) -> bool:
        return step >= 10  # the first report at the pause prunes

    ev = obj.evaluate(sc.paper_gains, stop_at_pause, order=list(range(10)))
    assert ev.pruned and ev.values is None
    # Every condition of the first group stopped at the pause; the second never flew.
    assert ev.condition_runs == pytest.approx(8 * CONDITION_CHECKPOINT, abs=0.05)
    # A "prune" after the first group's ends stops the candidate there ...
    ev = obj.evaluate(sc.paper_gains, lambda v, step: step < 8, order=list(range(10)))
    assert ev.pruned and ev.condition_runs == pytest.approx(8.0)
    # ... but after the last group there is no work left to save: the trial completes.
    ev = obj.evaluate(sc.paper_gains, lambda v, step: step in (8, 9), order=list(range(10)))
    assert not ev.pruned and ev.values is not None


@pytest.mark.parametrize(
    ("conditions", "needle"),
    [
        ({"k": 0}, "conditions.k"),
        ({"ranges": {"damping": -0.1}}, "must be in [0, 1)"),
        ({"alpha": 0.0}, "conditions.alpha"),
        ({"alpha": 1.5}, "conditions.alpha"),
        ({"ranges": {"X_foo": 0.1}}, "unknown coefficient or group 'X_foo'"),
        ({"aggregate": "median"}, "conditions.aggregate"),
        ({"current": [1, 2]}, "conditions.current"),
    ],
)
def test_bad_conditions_are_one_line_errors(conditions: dict, needle: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(TunerError) as err:
        _spec(conditions=conditions)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_the_bound_on_known_n_and_k() -> None:
    # No violation in N: eps = 1 - beta^(1/N), and N >= ln(1/beta) / ln(1/(1 - eps)).
    eps = violation_bound(300, 0, 0.05)
    assert math.isclose(eps, 1 - 0.05 ** (1 / 300))
    assert conditions_needed(eps, 0.05) == 300
    assert conditions_needed(0.01, 0.05) == 299
    # k violations: the binomial tail at eps is exactly beta (Clopper-Pearson).
    for n, k in ((1000, 3), (100, 10), (50, 49)):
        e = violation_bound(n, k, 0.05)
        assert math.isclose(stats.binom.cdf(k, n, e), 0.05, rel_tol=1e-6)
    assert violation_bound(10, 10) == 1.0
    with pytest.raises(ValueError):
        violation_bound(10, 11)


def test_spec_parsing() -> None:
    assert parse_spec("position<=0.03, yaw<=0.05") == {"position": 0.03, "yaw": 0.05}
    for bad, needle in (
        ("depth<=1", "unknown metric 'depth'"),
        ("position<0.03", "METRIC<=LIMIT"),
        ("position<=abc", "not a number"),
        ("position<=-1", ">= 0"),
    ):
        with pytest.raises(CertifyError, match=needle):
            parse_spec(bad)


def test_certify_reports_both_gain_sets_on_the_same_conditions() -> None:
    sc = get_scenario("station-real", duration=4.0)
    softer = Gains(tuple(q * 0.1 for q in sc.paper_gains.q), sc.paper_gains.r)
    rep = certify(
        {"paper": sc.paper_gains, "again": sc.paper_gains, "softer": softer},
        sc,
        n=6,
        seed=3,
        spec={"position": 10.0, "yaw": 0.0},
    ).to_json()
    g = rep["gains"]
    assert g["paper"] == g["again"]  # same conditions, same gains: the same report
    assert g["paper"]["metrics"] != g["softer"]["metrics"]
    p = g["paper"]
    assert p["violations"] == 6 and p["meets_spec"] == 0.0 and p["violation_bound"] == 1.0
    m = p["metrics"]["position"]
    assert m["median"] <= m["p90"] <= m["p99"] <= m["worst"]
    two = certify({"paper": sc.paper_gains}, sc, n=6, seed=3, processes=2).to_json()
    assert two["gains"]["paper"]["metrics"] == p["metrics"]
    assert np.isfinite(rep["seconds"])
    with pytest.raises(CertifyError):
        certify({"paper": sc.paper_gains}, sc, n=0)
