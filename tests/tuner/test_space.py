"""Search spaces: defaults, fixed, tied and scaled entries, and their validation."""

from __future__ import annotations

from pathlib import Path

import optuna
import pytest

from sim_core import PAPER_GAINS
from tuner.space import ENTRY_NAMES, SCALE_PARAM, SearchSpace, SearchSpaceError

BASE = PAPER_GAINS["spiral"]


def test_default_space_is_paper_times_or_over_1e3() -> None:
    space = SearchSpace.build(BASE)
    assert [p.name for p in space.parameters] == list(ENTRY_NAMES)
    qx = space.distributions["q_x"]
    assert qx.log and qx.low == pytest.approx(950e6 / 1e3) and qx.high == pytest.approx(950e9)
    assert space.to_gains(space.params_for(BASE)) == BASE


def test_fixed_tied_and_scale() -> None:
    space = SearchSpace.build(
        BASE,
        {
            "fixed": {"r_K": 50.0},
            "tied": [["q_x", "q_y"], ["q_phi", "q_theta"]],
            "scale": [0.1, 10],
            "bounds": {"q_x": [1e6, 1e12]},
        },
    )
    names = [p.name for p in space.parameters]
    assert "r_K" not in names and "q_y" not in names and "q_theta" not in names
    assert names[-1] == SCALE_PARAM
    assert space.distributions["q_x"].low == 1e6
    values = space.params_for(BASE) | {"q_x": 2e9, "q_phi": 5e6, SCALE_PARAM: 2.0}
    g = space.to_gains(values)
    assert g.q[0] == g.q[2] == 4e9  # tied x = y, times the scale
    assert g.q[6] == g.q[8] == 1e7
    assert g.r[3] == 50.0 and g.q[1] == 2 * BASE.q[1]


def test_suggest_through_optuna() -> None:
    space = SearchSpace.build(BASE, {"tied": [["r_X", "r_Y", "r_Z"]]})
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    trial = study.ask(space.distributions)
    g = space.suggest(trial).gains
    assert g.r[0] == g.r[1] == g.r[2]


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ({"bounds": {"q_x": [10.0, 10.0]}}, "empty or inverted"),
        ({"bounds": {"q_x": [10.0, 1.0]}}, "empty or inverted"),
        ({"bounds": {"q_x": [-1.0, 1.0]}}, "must be positive"),
        ({"bounds": {"q_x": [1.0, float("inf")]}}, "must be positive and finite"),
        ({"bounds": {"q_x": [float("nan"), 1.0]}}, "must be positive and finite"),
        ({"fixed": {"q_x": float("nan")}}, "fixed value of q_x must be positive and finite"),
        ({"scale": [1.0, float("inf")]}, "scale must be positive and finite"),
        ({"bounds": {"q_nope": [1.0, 2.0]}}, "unknown entry 'q_nope'"),
        ({"tied": [["q_x", "q_missing"]]}, "unknown entry 'q_missing'"),
        ({"tied": [["q_x"]]}, "at least two"),
        ({"tied": [["q_x", "r_X"]]}, "mixes Q and R"),
        ({"tied": [["q_x", "q_y"], ["q_y", "q_z"]]}, "more than one tie"),
        ({"fixed": {"q_x": 1.0}, "tied": [["q_x", "q_y"]]}, "both fixed and tied"),
        ({"fixed": {"q_x": 0.0}}, "positive"),
        ({"fixed": {"q_x": "big"}}, "fixed.q_x"),
        ({"factor": 1.0}, "greater than 1"),
        ({"scale": [2.0, 1.0]}, "empty or inverted"),
        ({"bogus": 1}, "Extra inputs"),
        ({"tied": [["q_x", "q_y"]], "bounds": {"q_y": [1.0, 2.0]}}, "set by its tie"),
        ({"fixed": dict.fromkeys(ENTRY_NAMES, 1.0)}, "no free entry"),
    ],
)
def test_bad_spaces(spec: dict[str, object], message: str) -> None:
    with pytest.raises(SearchSpaceError, match=message):
        SearchSpace.build(BASE, spec)


def test_space_from_yaml(tmp_path: Path) -> None:
    f = tmp_path / "space.yaml"
    f.write_text("fixed: {r_N: 10}\ntied: [[q_x, q_y]]\n")
    assert "r_N" in SearchSpace.from_yaml(BASE, f).fixed
    f.write_text("tied: [[q_x, q_nothing]]\n")
    with pytest.raises(SearchSpaceError, match=r"space.yaml: tied names unknown entry"):
        SearchSpace.from_yaml(BASE, f)
    f.write_text("tied: [[q_x\n")
    with pytest.raises(SearchSpaceError, match="cannot read"):
        SearchSpace.from_yaml(BASE, f)


def test_a_linear_group_entry_may_be_fixed_or_bounded_at_zero() -> None:
    # The command group's feedforward share is uniform over 0 .. 1: 0 (the paper's law) is
    # a value a study may fix it at, or a bound; a log entry's bound still must be positive.
    from tuner.candidate import groups_of

    groups = groups_of(["filter", "command"])
    fixed = SearchSpace.build(BASE, {"fixed": {"command.feedforward": 0.0}}, groups)
    assert "command.feedforward" not in fixed.distributions
    assert fixed.to_candidate({}).groups["command"]["feedforward"] == 0.0
    bounded = SearchSpace.build(BASE, {"bounds": {"command.feedforward": [0.0, 0.5]}}, groups)
    d = bounded.distributions["command.feedforward"]
    assert (d.low, d.high, d.log) == (0.0, 0.5, False)
    for spec, message in (
        ({"fixed": {"command.feedforward": 1.5}}, "within the bounds of the loop setting"),
        ({"bounds": {"command.lead_time": [0.0, 0.1]}}, "searched log-uniformly"),
        ({"fixed": {"command.feedforward": float("nan")}}, "positive and finite"),
    ):
        with pytest.raises(SearchSpaceError, match=message):
            SearchSpace.build(BASE, spec, groups)


def test_a_group_entrys_limits_are_its_loop_settings_bounds() -> None:
    # One set of bounds per setting: the filter's q_lin may be searched anywhere within the
    # loop setting's 1e-8 .. 1e4 (its default range 1e-5 .. 10 is only the default), and a
    # space past them is refused when the study is made, not in every trial.
    from sim_core.loop_settings import LOOP
    from tuner.candidate import groups_of

    groups = groups_of(["filter", "command"])
    for g in groups:
        for e in g.entries:
            assert e.limits() == (LOOP[e.setting].low, LOOP[e.setting].high)
            assert (e.unit, e.help) == (LOOP[e.setting].unit, LOOP[e.setting].help)
    wide = SearchSpace.build(BASE, {"bounds": {"filter.q_lin": [1e-8, 1e4]}}, groups)
    d = wide.distributions["filter.q_lin"]
    assert (d.low, d.high) == (1e-8, 1e4)
    for spec in (
        {"bounds": {"filter.q_lin": [1e-9, 1.0]}},
        {"bounds": {"filter.r_scale": [0.5, 1e5]}},
        {"fixed": {"command.lead_time": 11.0}},
    ):
        with pytest.raises(SearchSpaceError, match="within the bounds of the loop setting"):
            SearchSpace.build(BASE, spec, groups)
