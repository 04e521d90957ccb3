"""Objectives, studies on a real SQLite file, resume, export, and bad input."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from sim_core import Gains, get_scenario, load_gains, simulate
from tuner import (
    ObjectiveSpec,
    SdreObjective,
    StudySpec,
    TunerError,
    export_yaml,
    open_tuning,
    run_tuning,
    trial_gains,
)

optuna.logging.set_verbosity(optuna.logging.ERROR)
SHORT = 6.0  # s: long enough for a steady-state window, short enough for many trials


def _spec(**kw: object) -> StudySpec:
    base: dict[str, object] = {
        "name": "t1",
        "scenarios": ["station-dist"],
        "sampler": "hill",
        "n_trials": 8,
        "seed": 3,
        "duration": SHORT,
    }
    return StudySpec.parse(base | kw)


def test_paper_gains_score_their_own_weights() -> None:
    sc = get_scenario("spiral-path", duration=SHORT)
    obj = SdreObjective([sc])
    ev = obj.evaluate(sc.paper_gains)
    norm = ev.normalized["spiral-path"]
    for k in ("error", "iae", "energy", "peak"):
        assert norm[k] == pytest.approx(1.0, rel=1e-6)  # baseline ran with pause points
    w = obj.spec.weights
    att = norm["attitude"]  # 1 unless the paper's attitude error is below the 0.01 rad floor
    assert att == pytest.approx(
        ev.metrics["spiral-path"]["terms"]["attitude"] / max(obj.baselines[0].terms.attitude, 0.01)
    )
    expected = w.error + w.attitude * att + w.iae + w.energy + w.peak
    expected += w.saturation * norm["saturation"]
    assert ev.values == (pytest.approx(expected),)
    multi = SdreObjective([sc], ObjectiveSpec(kind="multi")).evaluate(sc.paper_gains)
    assert multi.values == (pytest.approx(max(1.0, att)), pytest.approx(1.0))


def test_diverging_candidate_is_a_failure_with_reason() -> None:
    sc = get_scenario("spiral", duration=2.0)
    ev = SdreObjective([sc]).evaluate(Gains((1e14, 1.0) * 6, (1e-4,) * 6))
    assert ev.values is None and ev.failure is not None and "diverged" in ev.failure


def test_intermediate_reports_can_prune() -> None:
    sc = get_scenario("station-dist", duration=SHORT)
    obj = SdreObjective([sc])
    steps: list[int] = []

    def report(value: float, step: int) -> bool:
        steps.append(step)
        return step >= 1

    ev = obj.evaluate(sc.paper_gains, report)
    assert ev.pruned and steps == [0, 1]


def test_study_records_everything_and_resumes(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'studies.db'}"
    tuning = open_tuning(_spec(), url)
    run_tuning(tuning)
    trials = tuning.study.get_trials()
    assert len(trials) == 8
    first = trials[0]
    assert first.user_attrs["paper"] is True and first.state == TrialState.COMPLETE
    assert trial_gains(first) == get_scenario("station-dist").paper_gains
    assert "trajectory" in first.user_attrs  # the paper's run is kept for comparison
    for t in trials:
        assert len(t.user_attrs["Q"]) == 12 and len(t.user_attrs["R"]) == 6
        if t.state == TrialState.COMPLETE:
            m = t.user_attrs["metrics"]["station-dist"]
            assert set(m["max_error"]) == {"x", "y", "z", "phi", "theta", "psi"}
        if t.state == TrialState.FAIL:
            assert t.user_attrs["failure"]
    best = tuning.study.best_trial
    assert best.user_attrs["trajectory"]["station-dist"]["t"][-1] == pytest.approx(SHORT)
    # Resume: a new process would do the same; the budget counts what is there.
    again = open_tuning(_spec(n_trials=12), url)
    assert len(again.finished_trials()) == 8 and again.remaining() == 4
    run_tuning(again)
    assert len(again.study.get_trials()) == 12
    assert sum(bool(t.user_attrs.get("paper")) for t in again.study.get_trials()) == 1


def test_resume_with_other_settings_is_refused(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    run_tuning(open_tuning(_spec(n_trials=2), url))
    with pytest.raises(TunerError, match="exists with other settings"):
        open_tuning(_spec(sampler="tpe"), url)


def test_export_round_trip(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    tuning = open_tuning(_spec(n_trials=6), url)
    run_tuning(tuning)
    text = export_yaml(tuning.study)
    f = tmp_path / "best.yaml"
    f.write_text(text)
    gains = load_gains(f)
    best = tuning.study.best_trial
    assert gains == trial_gains(best)
    prov = __import__("yaml").safe_load(text)["provenance"]
    assert prov["study"] == "t1" and prov["trial"] == best.number and prov["sampler"] == "hill"
    assert prov["seed"] == 3 and prov["scenarios"] == ["station-dist"]
    assert prov["sdre_tune_version"] and prov["exported_at"] and prov["loop"] is None
    # The exported gains reproduce the trial's metrics.
    res = simulate(get_scenario("station-dist", duration=SHORT), gains)
    stored = best.user_attrs["metrics"]["station-dist"]["max_error"]
    assert res.metrics.max_error["x"] == pytest.approx(stored["x"], rel=1e-9)


def test_the_export_names_the_loop_the_gains_were_tuned_in(tmp_path: Path) -> None:
    # A set tuned with the Riccati solve at 50 Hz is a set for that loop: its provenance says
    # so, and its stored metrics are those of that loop (flown again: the same error).
    spec = _spec(name="sp", n_trials=2, loop={"solve_period": 0.02})
    tuning = open_tuning(spec, f"sqlite:///{tmp_path / 'sp.db'}")
    run_tuning(tuning)
    prov = __import__("yaml").safe_load(export_yaml(tuning.study))["provenance"]
    assert prov["loop"] == {"solve_period": 0.02}
    best = tuning.study.best_trial
    sc = get_scenario("station-dist", duration=SHORT)
    stored = best.user_attrs["metrics"]["station-dist"]["max_error"]["x"]
    again = simulate(sc.with_overrides(solve_period=0.02), trial_gains(best))
    assert again.metrics.max_error["x"] == pytest.approx(stored, rel=1e-9)
    assert simulate(sc, trial_gains(best)).metrics.max_error["x"] != pytest.approx(stored, rel=1e-9)


def test_multi_objective_study(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'm.db'}"
    tuning = open_tuning(
        _spec(name="m", sampler="nsga2", objective={"kind": "multi"}, n_trials=10), url
    )
    run_tuning(tuning)
    front = tuning.study.best_trials
    assert front and all(len(t.values) == 2 for t in front)
    paper = tuning.paper_trial()
    assert paper is not None and paper.values[1] == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"sampler": "annealing"}, "unknown sampler 'annealing'"),
        ({"scenarios": ["moon"]}, "unknown scenario 'moon'"),
        ({"scenarios": []}, "at least one scenario"),
        ({"n_trials": 0}, "between 1 and"),
        ({"name": "../etc/passwd"}, "name"),
        ({"space": {"bounds": {"q_x": [5.0, 1.0]}}}, "empty or inverted"),
        ({"space": {"tied": [["q_x", "q_gone"]]}}, "unknown entry 'q_gone'"),
        ({"sampler": "ga", "objective": {"kind": "multi"}}, "single-objective"),
        ({"duration": -3.0}, "between 1 and 600"),
        ({"objective": {"failure_value": 1.0}}, "between 10 and 1e12"),
        ({"objective": {"failure_value": float("nan")}}, "between 10 and 1e12"),
        (
            {"sampler": "nsga2", "objective": {"kind": "multi", "failure_value": 100.0}},
            "scalar objective only",
        ),
        ({"objective": {"peak_cap": 0.0}}, "between 0.1 and 1e6"),
    ],
)
def test_bad_specs_leave_no_study(tmp_path: Path, kw: dict[str, object], message: str) -> None:
    url = f"sqlite:///{tmp_path / 'bad.db'}"
    with pytest.raises(TunerError, match=message):
        open_tuning(_spec(**kw), url)
    db = tmp_path / "bad.db"
    if db.exists():
        with sqlite3.connect(db) as con:
            assert con.execute("select count(*) from studies").fetchone()[0] == 0


@pytest.mark.parametrize("url", ["nosuchdb://x", "sqlite:////no/such/dir/x.db", ""])
def test_unreadable_storage(url: str) -> None:
    with pytest.raises(TunerError, match="storage"):
        open_tuning(_spec(), url)


def test_spec_is_stored_with_the_study(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    tuning = open_tuning(_spec(n_trials=1), url)
    stored = json.loads(tuning.study.user_attrs["sdre_tune_spec"])
    assert stored["sampler"] == "hill" and stored["scenarios"] == ["station-dist"]


@pytest.mark.parametrize("sampler", ["random", "tpe", "hill"])
def test_parallel_jobs_share_one_study_and_draw_distinct_candidates(
    tmp_path: Path, sampler: str
) -> None:
    url = f"sqlite:///{tmp_path / 'j.db'}"
    tuning = open_tuning(_spec(name="jobs", sampler=sampler, n_trials=15, duration=3.0), url)
    run_tuning(tuning, n_jobs=2)
    trials = tuning.study.get_trials()
    # Two worker processes claim each trial from one count: a study asked for 15 runs 15
    # (before the claim, both could start one when 14 were done: 16).
    assert len(trials) == 15 and all(t.state.is_finished() for t in trials)
    assert sum(bool(t.user_attrs.get("paper")) for t in trials) == 1
    # Each process seeded alike would draw the same candidates (measured before the seeding
    # rule: random 8 distinct of 15, tpe 10): every trial must be a new candidate.
    candidates = {tuple(sorted(t.params.items())) for t in trials}
    assert len(candidates) == len(trials), f"{len(candidates)} distinct of {len(trials)}"


def test_failure_value_scores_failed_candidates(tmp_path: Path) -> None:
    # Every entry but q_x fixed where the Riccati solve cannot be made accurate: all but the
    # paper's trial fail, and with failure_value they are complete trials scored 1000.
    from tuner.space import ENTRY_NAMES

    fixed = {n: (1e14 if n.startswith("q_") else 1e-6) for n in ENTRY_NAMES if n != "q_x"}
    spec = _spec(
        sampler="random",
        n_trials=4,
        objective={"failure_value": 1000.0},
        space={"fixed": fixed, "bounds": {"q_x": [1e13, 1e15]}},
    )
    tuning = open_tuning(spec, f"sqlite:///{tmp_path / 'fv.db'}")
    run_tuning(tuning)
    trials = tuning.study.get_trials()
    failed = [t for t in trials if "failure" in t.user_attrs]
    assert all(t.state == TrialState.COMPLETE and t.value == 1000.0 for t in failed)
    assert all(
        "Riccati" in t.user_attrs["failure"] or "diverged" in t.user_attrs["failure"]
        for t in failed
    )
    # Even the "paper" trial fails here (the fixed entries override it): nothing ran, so
    # there is no best to show or export, although Optuna has a best trial.
    assert len(failed) == 4 and tuning.study.best_trial.value == 1000.0
    from tuner.study import best_of

    assert best_of(tuning.study) == []
    with pytest.raises(ValueError, match="no completed trial"):
        export_yaml(tuning.study)


def test_peak_cap_penalizes_only_above_the_cap() -> None:
    sc = get_scenario("spiral", duration=SHORT)
    free = SdreObjective([sc])
    capped = SdreObjective([sc], ObjectiveSpec(peak_cap=0.5))
    loose = SdreObjective([sc], ObjectiveSpec(peak_cap=10.0))
    ev = free.evaluate(sc.paper_gains)
    norm = ev.normalized[sc.name]
    assert norm["peak"] == pytest.approx(1.0)
    assert loose.scalar(norm) == pytest.approx(free.scalar(norm))
    assert capped.scalar(norm) == pytest.approx(free.scalar(norm) + 20.0 * 0.5)


def test_tpe_ranks_a_failed_candidate_after_a_pruned_one(tmp_path: Path) -> None:
    # A candidate scored with failure_value is a complete trial for Optuna, and TPE ranks
    # every complete trial before every pruned one: unless the trial says it failed (a
    # constraint), a study with few complete trials learns from its failures as from its
    # best. The paper's trial runs, the enqueued one (every entry where the solve cannot be
    # made accurate, as above) fails; each trial carries the constraint.
    from tuner.space import ENTRY_NAMES

    bad = {n: (1e14 if n.startswith("q_") else 1e-6) for n in ENTRY_NAMES}
    paper = get_scenario("station-dist").paper_gains
    paper_entries = dict(zip(ENTRY_NAMES, (*paper.q, *paper.r), strict=True))
    bounds = {n: sorted((paper_entries[n], bad[n])) for n in ENTRY_NAMES}
    spec = _spec(
        sampler="tpe", n_trials=3, objective={"failure_value": 1000.0}, space={"bounds": bounds}
    )
    tuning = open_tuning(spec, f"sqlite:///{tmp_path / 'c.db'}")
    tuning.study.enqueue_trial(bad)
    run_tuning(tuning)
    ran, fail, *_ = tuning.study.get_trials()  # the paper's, then the enqueued one
    assert ran.user_attrs.get("paper") and "failure" not in ran.user_attrs
    assert fail.state == TrialState.COMPLETE and fail.value == 1000.0
    assert "failure" in fail.user_attrs
    assert fail.constraints == {"failed": 1.0}
    assert ran.constraints == {"failed": 0.0}
    # A pruned candidate did not fail (it carries 0 too); one with no value did.
    from tuner.objective import Evaluation

    assert not Evaluation(values=None, pruned=True).failed
    assert Evaluation(values=None).failed and Evaluation((1.0,), failure="diverged").failed
    assert not Evaluation((1.0,)).failed

    # What the constraint buys, in Optuna's own split of the trials into TPE's "good" and
    # "bad" groups (a private function: this pins the behaviour the constraint relies on).
    from optuna.samplers._tpe.sampler import _split_trials
    from optuna.trial import create_trial

    study = optuna.create_study()
    dist = {"x": optuna.distributions.FloatDistribution(0.0, 1.0)}
    pruned = create_trial(
        state=TrialState.PRUNED,
        params={"x": 0.5},
        distributions=dist,
        intermediate_values={0: 0.8},
        system_attrs={"constraints:failed": 0.0},
    )
    failed = create_trial(
        value=1000.0,
        params={"x": 0.9},
        distributions=dist,
        system_attrs={"constraints:failed": 1.0},
    )
    unmarked = create_trial(value=1000.0, params={"x": 0.9}, distributions=dist)
    for t in (pruned, failed, unmarked):
        study.add_trial(t)
    pruned_t, failed_t, unmarked_t = study.get_trials()
    below, _ = _split_trials(study, [pruned_t, failed_t], 1)
    assert [t.number for t in below] == [pruned_t.number]
    below, _ = _split_trials(study, [pruned_t, unmarked_t], 1)
    assert [t.number for t in below] == [unmarked_t.number]  # what happened before


def test_a_stored_spec_of_version_1_is_read_in_its_old_meaning(tmp_path: Path) -> None:
    # Version 1 (no spec_version) called the white-noise preset "typical"; version 2 calls it
    # "raw" and "typical" is the multi-rate suite. A study made then flies the white noise.
    from sim_core.realism import SENSOR_PRESETS
    from tuner.storage import STUDY_SPEC
    from tuner.study import SPEC_VERSION, TunerError

    url = f"sqlite:///{tmp_path / 'v1.db'}"
    tuning = open_tuning(_spec(name="old", n_trials=1, loop={"sensors": "raw"}), url)
    v1 = tuning.spec.identity()
    v1.pop("spec_version")
    v1["loop"] = {**v1["loop"], "sensors": "typical"}
    tuning.study.set_user_attr(STUDY_SPEC, json.dumps(v1))  # as version 1 stored it
    old = StudySpec.from_stored({**v1, "n_trials": 1})
    sc = old.build_scenarios()[0]
    assert sc.sensor_suite is None and sc.sensor_noise == SENSOR_PRESETS["raw"]
    now = StudySpec.from_stored({**v1, "n_trials": 1, "spec_version": SPEC_VERSION})
    assert now.build_scenarios()[0].sensor_suite == "typical"
    # A resume is compared in that meaning: "raw" is the same study, "typical" is not.
    open_tuning(_spec(name="old", n_trials=2, loop={"sensors": "raw"}), url)
    with pytest.raises(TunerError, match="exists with other settings"):
        open_tuning(_spec(name="old", n_trials=2, loop={"sensors": "typical"}), url)
    with pytest.raises(TunerError, match="stored spec of version 3"):
        StudySpec.from_stored({**v1, "n_trials": 1, "spec_version": 3})
    assert json.loads(tuning.study.user_attrs[STUDY_SPEC]).get("spec_version") is None
    fresh = open_tuning(_spec(name="new", n_trials=1), url)
    assert json.loads(fresh.study.user_attrs[STUDY_SPEC])["spec_version"] == SPEC_VERSION
