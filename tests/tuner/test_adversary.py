"""Worst cases: the search over the conditions' space, adversarial robust studies (the set
grows, the best is chosen on the largest set, reproducible), the certification's worst-case
part, and bad input. Real runs and real studies on SQLite files."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import optuna
import pytest

from sim_core import get_scenario
from tuner import StudySpec, TunerError, open_tuning, run_tuning
from tuner.adversary import fly, position_score, search
from tuner.candidate import as_candidate
from tuner.certify import CertifyError, certify
from tuner.conditions import AdversarialSpec, ConditionsSpec
from tuner.storage import CONDITION_SET, START
from tuner.study import added_conditions, best_of

optuna.logging.set_verbosity(optuna.logging.ERROR)
SHORT = 4.0


def _spec(name: str = "adv", **kw: Any) -> StudySpec:
    base: dict[str, Any] = {
        "name": name,
        "scenarios": ["station-dist"],
        "sampler": "random",
        "n_trials": 11,
        "seed": 1,
        "duration": SHORT,
        "conditions": {"k": 4, "adversarial": {"every": 4, "budget": 4, "max_added": 2}},
    }
    return StudySpec.parse(base | kw)


def test_the_search_stays_in_the_ranges_and_its_find_is_reproducible() -> None:
    sc = get_scenario("station-dist", duration=SHORT)
    cand = as_candidate(sc.paper_gains)
    cspec = ConditionsSpec(current=[0.2, 0.1, 0.0])
    found = search(sc, cand, cspec, 6, seed=7)
    assert found.runs == 6
    half = cspec.coefficient_ranges()
    for name, f in found.condition.perturb:
        assert 1 - half[name] - 1e-12 <= f <= 1 + half[name] + 1e-12
    assert abs(found.condition.current[0]) <= 0.2 and abs(found.condition.current[1]) <= 0.1
    assert found.condition.current[2] == 0.0
    # The same seed, the same condition; flown again, the same score.
    assert search(sc, cand, cspec, 6, seed=7).condition == found.condition
    (again,) = fly(sc, cand, [found.condition])
    assert position_score(again) == pytest.approx(found.score, rel=1e-12)
    assert search(sc, cand, cspec, 6, seed=8).condition != found.condition


def test_an_adversarial_study_grows_its_set_and_chooses_on_the_largest(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    tuning = open_tuning(_spec(), url)
    run_tuning(tuning)
    trials = tuning.study.trials
    found = added_conditions(tuning.study)
    assert [f["trial"] for f in found] == [4, 8]  # at every 4th trial, at most 2
    sets = [t.user_attrs[CONDITION_SET] for t in trials]
    assert sets == [4] * 4 + [5] * 4 + [6] * 3
    # After each search the best it was run against is flown again on the grown set.
    for f in found:
        again = [
            t
            for t in trials
            if t.user_attrs.get(START) == {"kind": "re-score", "trial": f["against"]}
        ]
        assert len(again) == 1 and again[0].params == trials[f["against"]].params
        assert again[0].user_attrs[CONDITION_SET] == trials[f["trial"]].user_attrs[CONDITION_SET]
    (best,) = best_of(tuning.study)
    assert best.user_attrs[CONDITION_SET] == 6
    on_six = [t for t in trials if t.user_attrs[CONDITION_SET] == 6 and t.values is not None]
    assert best.values[0] == min(t.values[0] for t in on_six)
    # A resume flies the stored set: no search twice, the same conditions.
    again = open_tuning(_spec(n_trials=13), url)
    assert len(again.objective.conditions) == 4  # grown at its next trial
    run_tuning(again)
    assert added_conditions(again.study) == found
    assert all(t.user_attrs[CONDITION_SET] == 6 for t in again.study.trials[11:])


def test_an_adversarial_study_is_reproducible(tmp_path: Path) -> None:
    runs = []
    for i in range(2):
        tuning = open_tuning(_spec(f"r{i}", sampler="tpe"), f"sqlite:///{tmp_path / 's.db'}")
        run_tuning(tuning)
        runs.append(tuning.study)
    assert added_conditions(runs[0]) == added_conditions(runs[1])
    assert [t.params for t in runs[0].trials] == [t.params for t in runs[1].trials]
    assert [t.values for t in runs[0].trials] == [t.values for t in runs[1].trials]


@pytest.mark.parametrize(
    ("adversarial", "needle"),
    [
        ({"every": 0}, "every: Value error, must be between 1 and 10000"),
        ({"budget": 3}, "budget: Value error, the worst-case budget must be between 4 and 1024"),
        ({"max_added": 33}, "max_added: Value error, must be between 1 and 32"),
        ({"evry": 3}, "evry"),
    ],
)
def test_bad_adversarial_settings_are_one_line_errors(
    adversarial: dict[str, Any], needle: str
) -> None:
    with pytest.raises(TunerError, match=needle) as err:
        _spec(conditions={"k": 4, "adversarial": adversarial})
    assert "\n" not in str(err.value)
    with pytest.raises(TunerError, match="adversarial conditions need the scalar objective"):
        _spec(objective={"kind": "multi"}, sampler="nsga2")


def test_the_certification_reports_each_sets_worst_case_found() -> None:
    sc = get_scenario("station-dist", duration=SHORT)
    stiff = sc.paper_gains.scaled(10.0, sc.paper_gains.q, 1.0, sc.paper_gains.r)
    gains = {"paper": sc.paper_gains, "stiff": stiff}
    cert = certify(gains, sc, n=4, seed=3, worst_case=6).to_json()
    for label in gains:
        w = cert["gains"][label]["worst_case"]
        assert w["runs"] == 6 and not w["diverged"]
        # The worst case found is at least as bad as the held-out draws' worst (a search
        # of its own draws and their neighbours; here it need not be worse: it is reported).
        assert math.isfinite(w["position"]) and w["position"] > 0
        assert set(w["condition"]) == {"perturb", "noise_seed", "current"}
    # Both sets searched from the same draws: the same first half of candidate conditions.
    assert certify(gains, sc, n=4, seed=3, worst_case=6).to_json()["gains"] == cert["gains"]
    assert "worst_case" not in certify(gains, sc, n=4, seed=3).to_json()["gains"]["paper"]
    for bad in (1, 1025, -1):
        with pytest.raises(CertifyError, match="worst-case search takes 0"):
            certify(gains, sc, n=4, worst_case=bad)


def test_searches_due() -> None:
    adv = AdversarialSpec(every=5, max_added=3)
    assert [adv.searches_due(n) for n in (0, 4, 5, 9, 10, 15, 100)] == [0, 0, 1, 1, 2, 3, 3]
