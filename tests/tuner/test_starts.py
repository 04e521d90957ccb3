"""Where a study starts: the known good point, warm starts from stored studies (carried
across scenarios and vehicles, CMA-ES's prior, reproducible, in the export), a robust study's
space, and bad input. Real studies on SQLite files."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import optuna
import pytest
import yaml

from sim_core import get_scenario
from tuner import StudySpec, TunerError, export_yaml, open_tuning, run_tuning
from tuner.groups import COMMAND
from tuner.missions import build_scenario, mission_from_file
from tuner.samplers import make_sampler
from tuner.space import ROBUST_SPACE, SearchSpace
from tuner.starts import PRIOR, WarmStart, parse_warm
from tuner.storage import START, STUDY_WARM_START, trial_candidate

optuna.logging.set_verbosity(optuna.logging.ERROR)
ROOT = Path(__file__).resolve().parents[2]
SURVEY = mission_from_file(ROOT / "examples" / "bluerov2-survey.yaml")


def _spec(name: str, **kw: Any) -> StudySpec:
    base: dict[str, Any] = {
        "name": name,
        "scenarios": ["station-dist"],
        "sampler": "random",
        "n_trials": 6,
        "seed": 1,
        "duration": 4.0,
    }
    return StudySpec.parse(base | kw)


def _run(spec: StudySpec, url: str) -> optuna.Study:
    tuning = open_tuning(spec, url)
    run_tuning(tuning)
    return tuning.study


def _ranked(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    done = [t for t in study.trials if t.values is not None and "failure" not in t.user_attrs]
    return sorted(done, key=lambda t: (t.values[0], t.number))


def test_the_command_groups_known_good_point_is_its_feedforward_and_the_lag() -> None:
    # -nav: the box's 0.1 s lag; the survey flies the thrusters (each lags 0.1 s, the file);
    # a loop without lag gets a lead of 0 (clipped into the space's bounds when enqueued).
    assert COMMAND.recommended(get_scenario("station-nav")) == {
        "lead_time": 0.1,
        "feedforward": 1.0,
    }
    survey = build_scenario("bluerov2-survey", [SURVEY], None)
    assert survey.thrusters() is not None
    assert COMMAND.recommended(survey) == {"lead_time": 0.1, "feedforward": 1.0}
    assert COMMAND.recommended(get_scenario("station"))["lead_time"] == 0.0
    assert COMMAND.to_json()["recommended"]  # /meta says why


def test_a_study_tries_the_known_good_point_after_its_baseline(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    spec = _spec("kg", scenarios=["station-nav"], groups=["filter", "command"], n_trials=3)
    trials = _run(spec, url).trials
    paper, good = trials[0], trials[1]
    assert paper.user_attrs["paper"] and START not in paper.user_attrs
    assert good.user_attrs[START] == {"kind": "known-good", "groups": ["command"]}
    assert good.params["command.feedforward"] == 1.0
    assert good.params["command.lead_time"] == pytest.approx(0.1)
    # Everything else is the baseline's: the gains and the filter's defaults.
    assert {k: v for k, v in good.params.items() if not k.startswith("command.")} == {
        k: v for k, v in paper.params.items() if not k.startswith("command.")
    }
    assert START not in trials[2].user_attrs  # the sampler's from here
    # No group with a point, or no room in the budget: no start.
    plain = _run(_spec("plain", n_trials=2), url).trials
    assert all(START not in t.user_attrs for t in plain)
    one = _run(_spec("one", scenarios=["station-nav"], groups=["command"], n_trials=1), url)
    assert len(one.trials) == 1


def test_a_warm_start_enqueues_the_sources_best_carried_to_its_baseline(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    src = _run(_spec("src", groups=["filter"], n_trials=8), url)
    best = _ranked(src)[:3]
    # Another scenario of the same vehicle, and a group the source did not tune.
    spec = _spec("dst", scenarios=["spiral-dist"], groups=["filter", "command"], n_trials=7)
    spec = spec.model_copy(update={"warm_start": "src:3"})
    spec = StudySpec.parse(spec.model_dump())
    dst = _run(spec, url)
    starts = [t for t in dst.trials if t.user_attrs.get(START, {}).get("kind") == "warm"]
    assert [t.user_attrs[START]["trial"] for t in starts] == [t.number for t in best]
    assert all(t.user_attrs[START]["study"] == "src" for t in starts)
    assert dst.trials[1].user_attrs[START]["kind"] == "known-good"  # the baseline's first
    src_base = get_scenario("station-dist").paper_gains
    dst_base = get_scenario("spiral-dist").paper_gains
    for s, d in zip(best, starts, strict=True):
        cs, cd = trial_candidate(s), trial_candidate(d)
        for ws, wd, bs, bd in zip(
            (*cs.gains.q, *cs.gains.r),
            (*cd.gains.q, *cd.gains.r),
            (*src_base.q, *src_base.r),
            (*dst_base.q, *dst_base.r),
            strict=True,
        ):
            assert wd == pytest.approx(bd * ws / bs, rel=1e-12)
        assert cd.groups["filter"] == pytest.approx(cs.groups["filter"])  # physical: as is
        assert cd.groups["command"] == COMMAND.defaults()  # the source had none
    stored = WarmStart.from_json(dst.user_attrs[STUDY_WARM_START])
    assert stored.source == "src" and stored.n == 3 and len(stored.trials) <= PRIOR
    # The export names the source study and the start a trial was.
    prov = yaml.safe_load(export_yaml(dst, trial=starts[0]))["provenance"]
    assert prov["warm_start"] == "src:3" and prov["start"]["study"] == "src"


def test_a_warm_start_from_another_vehicle_is_bryson_normalized(tmp_path: Path) -> None:
    # The survey's baseline is Bryson's rule on the BlueROV2 Heavy; Proteo's the paper's:
    # each weight keeps its ratio to its study's baseline.
    url = f"sqlite:///{tmp_path / 's.db'}"
    src = _run(_spec("rov2", scenarios=[], missions=[SURVEY], n_trials=5, duration=3.0), url)
    best = _ranked(src)[0]
    dst = _run(_spec("proteo", warm_start="rov2:1", n_trials=3), url)
    warm = dst.trials[1]
    assert warm.user_attrs[START] == {"kind": "warm", "study": "rov2", "trial": best.number}
    bryson = build_scenario("bluerov2-survey", [SURVEY], None).paper_gains
    paper = get_scenario("station-dist").paper_gains
    got, was = trial_candidate(warm).gains, trial_candidate(best).gains
    assert got.q[0] == pytest.approx(paper.q[0] * was.q[0] / bryson.q[0], rel=1e-12)
    assert got.r[5] == pytest.approx(paper.r[5] * was.r[5] / bryson.r[5], rel=1e-12)


def test_warm_started_studies_are_reproducible_and_cmaes_takes_the_prior(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    _run(_spec("src", n_trials=12), url)
    runs = [
        _run(_spec(f"w{i}", sampler="tpe", seed=5, n_trials=8, warm_start="src:2"), url)
        for i in range(2)
    ]
    assert [t.params for t in runs[0].trials] == [t.params for t in runs[1].trials]
    # CMA-ES gets the carried set as its prior (source_trials); a mismatch of the space
    # would raise "No compatible source_trials" at its first sampled trial.
    tuning = open_tuning(_spec("cma", sampler="cmaes", n_trials=6, warm_start="src:2"), url)
    run_tuning(tuning)
    assert len([t for t in tuning.study.trials if t.state.is_finished()]) == 6
    warm = WarmStart.from_json(tuning.study.user_attrs[STUDY_WARM_START])
    space = SearchSpace.build(get_scenario("station-dist").paper_gains)
    prior = warm.prior(space)
    assert len(prior) == len(warm.trials) and prior[0].value == warm.trials[0][1]
    inner = make_sampler("cmaes", seed=1, source_trials=prior)._build(1)  # type: ignore[attr-defined]
    assert inner._source_trials == prior


@pytest.mark.parametrize(
    ("warm", "kw", "needle"),
    [
        ("nosuch", {}, "no study named 'nosuch'"),
        ("src:0", {}, "N must be between 1 and 1000"),
        ("src:1001", {}, "N must be between 1 and 1000"),
        ("src:6", {"n_trials": 6}, "room for 5 warm-start trials"),
        ("bad name!", {}, "expected STUDY or STUDY:N"),
        ("dst:2", {}, "cannot warm-start from itself"),
        ("empty", {}, "no candidate that ran"),
        ("src:2", {"space": {"bounds": {"q_x": [1.0, 2.0]}}}, "q_x outside their bounds"),
    ],
)
def test_bad_warm_starts_are_one_line_errors(
    tmp_path: Path, warm: str, kw: dict[str, Any], needle: str
) -> None:
    url = f"sqlite:///{tmp_path / 's.db'}"
    _run(_spec("src", n_trials=3), url)
    open_tuning(_spec("empty", n_trials=1), url)  # made, never run
    with pytest.raises(TunerError, match=needle.replace("(", r"\(")) as err:
        open_tuning(_spec("dst", warm_start=warm, **kw), url)
    assert "\n" not in str(err.value)
    names = [s.study_name for s in optuna.get_all_study_summaries(url)]
    assert "dst" not in names  # nothing half-made


def test_parse_warm() -> None:
    assert parse_warm("a.b-c_1") == ("a.b-c_1", None)
    assert parse_warm("x:25") == ("x", 25)


def test_a_robust_study_defaults_to_the_narrow_space() -> None:
    robust = _spec("r", conditions={"k": 4})
    assert robust.space.factor == ROBUST_SPACE["factor"]
    assert robust.space.scale == tuple(ROBUST_SPACE["scale"])
    nominal = _spec("n")
    assert nominal.space.factor == 1000.0 and nominal.space.scale is None
    # What the user set is theirs, a null scale included; the stored spec reads back the same.
    mine = _spec("m", conditions={"k": 4}, space={"factor": 100.0, "scale": None})
    assert mine.space.factor == 100.0 and mine.space.scale is None
    assert StudySpec.from_stored(robust.stored()).identity() == robust.identity()
