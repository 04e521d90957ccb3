"""Parameter groups of a candidate: registration, the search space, files, and a study that
tunes a group with the gains (in process; through the real service: tests/dashboard)."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import optuna
import pytest
import yaml

from sim_core import Gains, get_scenario, simulate
from tuner import candidate as cd
from tuner import storage as st
from tuner.candidate import Candidate, CandidateError, Entry, Group
from tuner.export import export_yaml
from tuner.space import SearchSpace, SearchSpaceError
from tuner.study import StudySpec, TunerError, open_tuning, run_tuning

BASE = get_scenario("station").paper_gains

#: A group with memory-free effect on the loop: the thruster lag every axis flies.
TOY = Group(
    "toylag",
    "Thruster lag (a test group)",
    (
        Entry("tau", "s", "first-order lag of every axis", 0.02, 0.4, 0.1),
        Entry("unused", "-", "an entry the loop ignores, searched linearly", -1.0, 1.0, 0.0, False),
    ),
    apply=lambda sc, v: sc.with_overrides(thruster_lag=[v["tau"]]),
)


@pytest.fixture
def toy() -> Iterator[Group]:
    cd.register(TOY)
    yield TOY
    cd._REGISTRY.pop(TOY.name, None)


def test_a_group_is_searched_with_the_gains_and_gives_its_defaults_to_the_paper(
    toy: Group,
) -> None:
    space = SearchSpace.build(BASE, {"bounds": {"toylag.tau": [0.05, 0.2]}}, (toy,))
    names = [p.name for p in space.parameters]
    assert names[-2:] == ["toylag.tau", "toylag.unused"]
    assert space.distributions["toylag.tau"].low == 0.05
    assert space.distributions["toylag.tau"].log
    assert not space.distributions["toylag.unused"].log
    paper = space.params_for(BASE)
    assert paper["toylag.tau"] == 0.1 and paper["toylag.unused"] == 0.0
    cand = space.to_candidate(paper)
    assert cand.gains == BASE
    assert cand.groups == {"toylag": {"tau": 0.1, "unused": 0.0}}
    assert cand.values() == [*BASE.q, *BASE.r, 0.1, 0.0]
    assert cd.entry_names(["toylag"])[18:] == ["toylag.tau", "toylag.unused"]
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    trial = study.ask(space.distributions)
    drawn = space.suggest(trial)
    assert drawn.groups["toylag"]["tau"] == trial.params["toylag.tau"]


def test_a_group_entry_can_be_fixed_but_not_tied(toy: Group) -> None:
    space = SearchSpace.build(BASE, {"fixed": {"toylag.tau": 0.3}}, (toy,))
    assert "toylag.tau" not in space.distributions
    assert space.to_candidate({}).groups["toylag"]["tau"] == 0.3
    with pytest.raises(SearchSpaceError, match="outside its range"):
        SearchSpace.build(BASE, {"fixed": {"toylag.tau": 9.0}}, (toy,))
    with pytest.raises(SearchSpaceError, match="only gains can be tied"):
        SearchSpace.build(BASE, {"tied": [["toylag.tau", "toylag.unused"]]}, (toy,))
    with pytest.raises(SearchSpaceError, match=r"unknown entry 'toylag\.tau'"):
        SearchSpace.build(BASE, {"bounds": {"toylag.tau": [0.1, 0.2]}})  # group not tuned


def test_the_group_changes_the_loop_it_flies(toy: Group) -> None:
    sc = get_scenario("station").with_overrides(duration=3.0)
    slow = Candidate(BASE, {"toylag": {"tau": 0.4, "unused": 0.0}})
    fast = Candidate(BASE, {"toylag": {"tau": 0.02, "unused": 0.0}})
    assert slow.adjust(sc).thruster_lag == (0.4,) * 6
    a = simulate(slow.adjust(sc), BASE).summary()["iae_position"]
    b = simulate(fast.adjust(sc), BASE).summary()["iae_position"]
    assert a != b


@pytest.mark.parametrize(
    ("group", "message"),
    [
        (Group("gains", "t", TOY.entries, TOY.apply), "not 'gains'"),
        (Group("Bad", "t", TOY.entries, TOY.apply), "lower-case"),
        (Group("empty", "t", (), TOY.apply), "no entry"),
        (Group("two", "t", (TOY.entries[0],) * 2, TOY.apply), "twice"),
        (Group("inv", "t", (Entry("a", "s", "", 1.0, 0.5, 0.7),), TOY.apply), "low < high"),
        (Group("neg", "t", (Entry("a", "s", "", -1.0, 1.0, 0.0),), TOY.apply), "positive"),
        (Group("out", "t", (Entry("a", "s", "", 1.0, 2.0, 3.0),), TOY.apply), "outside"),
    ],
)
def test_a_bad_group_is_refused_in_one_line(group: Group, message: str) -> None:
    with pytest.raises(CandidateError, match=message) as err:
        cd.register(group)
    assert "\n" not in str(err.value)
    assert group.name not in cd._REGISTRY or group.name == "gains"


def test_another_group_of_the_same_name_is_refused(toy: Group) -> None:
    cd.register(toy)  # the same one again: a no-op
    other = Group("toylag", "another", TOY.entries[:1], TOY.apply)
    with pytest.raises(CandidateError, match="another group named 'toylag'"):
        cd.register(other)


def test_a_plugin_module_registers_its_group(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "plugin_probe_group.py").write_text(
        "from tuner.candidate import Entry, Group, register\n"
        "register(Group('probe', 'probe', (Entry('k', '-', 'k', 1.0, 2.0, 1.5),),"
        " apply=lambda sc, v: sc))\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv(cd.PLUGINS_ENV, "plugin_probe_group")
    try:
        assert "probe" in cd.group_names()
        assert cd.get_group("probe").defaults() == {"k": 1.5}
    finally:
        cd._REGISTRY.pop("probe", None)
        sys.modules.pop("plugin_probe_group", None)
        cd._LOADED.discard("plugin_probe_group")
    monkeypatch.setenv(cd.PLUGINS_ENV, "no_such_plugin_module")
    with pytest.raises(CandidateError, match="cannot import 'no_such_plugin_module'"):
        cd.group_names()


def test_a_gains_file_carries_its_groups(toy: Group, tmp_path: Path) -> None:
    f = tmp_path / "g.yaml"
    doc = {"Q": list(BASE.q), "R": list(BASE.r), "toylag": {"tau": 0.2}, "provenance": {}}
    f.write_text(yaml.safe_dump(doc))
    cand = cd.load_candidate(str(f))
    assert cand.gains == BASE and cand.groups == {"toylag": {"tau": 0.2, "unused": 0.0}}
    f.write_text(yaml.safe_dump({**doc, "toylag": {"nope": 1.0}}))
    with pytest.raises(CandidateError, match="no entry 'nope'"):
        cd.load_candidate(str(f))
    f.write_text(yaml.safe_dump({**doc, "toylag": {"tau": "fast"}}))
    with pytest.raises(CandidateError, match="finite number"):
        cd.load_candidate(str(f))


def test_a_study_tunes_stores_and_exports_a_group(toy: Group, tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'g.db'}"
    spec = StudySpec.parse(
        {
            "name": "grp",
            "scenarios": ["station"],
            "sampler": "random",
            "n_trials": 6,
            "seed": 4,
            "duration": 3.0,
            "groups": ["toylag"],
            "pruner": "none",
        }
    )
    tuning = open_tuning(spec, url)
    run_tuning(tuning)
    trials = [t for t in tuning.study.get_trials() if t.state.is_finished()]
    assert len(trials) == 6
    taus = {t.params["toylag.tau"] for t in trials}
    assert len(taus) == 6  # searched: every trial drew its own
    for t in trials:
        assert st.trial_groups(t.user_attrs)["toylag"]["tau"] == t.params["toylag.tau"]
        assert st.trial_values(t.user_attrs)[18] == t.params["toylag.tau"]
    paper = st.paper_trial(trials)
    assert paper is not None and paper.user_attrs[st.GROUPS]["toylag"] == {
        "tau": 0.1,
        "unused": 0.0,
    }
    text = export_yaml(tuning.study)
    doc = yaml.safe_load(text)
    best = min((t for t in trials if t.values), key=lambda t: t.values[0])
    assert doc["toylag"]["tau"] == best.params["toylag.tau"]
    f = tmp_path / "best.yaml"
    f.write_text(text)
    assert cd.load_candidate(str(f)) == st.trial_candidate(best)


def test_a_study_naming_an_unknown_group_is_refused() -> None:
    with pytest.raises(TunerError, match="unknown parameter group 'nope'"):
        StudySpec.parse({"name": "x", "scenarios": ["station"], "groups": ["nope"]})
    with pytest.raises(TunerError, match="named twice"):
        StudySpec.parse({"name": "x", "scenarios": ["station"], "groups": ["a", "a"]})


def test_gains_alone_are_a_candidate_with_no_group() -> None:
    c = cd.as_candidate(Gains(BASE.q, BASE.r))
    assert c.groups == {} and c.values() == [*BASE.q, *BASE.r]
    assert cd.entry_names() == list(cd.GAIN_ENTRIES)


def test_the_exported_robust_nav_set_flies_its_filter_and_command() -> None:
    # The export of benchmarks/nav_study.py (README): read back as simulate --gains reads it,
    # its filter and command sections change the loop, and it tracks far better than the
    # paper's gains in that loop (the same deterministic run, seed and all).
    root = Path(__file__).parents[2]
    cand = cd.load_candidate(str(root / "docs" / "tuned" / "spiral-path-nav-robust.yaml"))
    assert set(cand.groups) == {"filter", "command"}
    sc = get_scenario("spiral-path-nav")
    assert cand.adjust(sc).filter_r_scale == cand.groups["filter"]["r_scale"]
    tuned = simulate(cand.adjust(sc), cand.gains).summary()["max_error"]
    paper = simulate(sc).summary()["max_error"]
    pos = [max(e[k] for k in "xyz") for e in (tuned, paper)]
    assert pos[0] < 0.6 * pos[1], pos
