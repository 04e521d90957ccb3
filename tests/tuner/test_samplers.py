"""Our samplers through Optuna's own conformance suite, plus reproducibility and cooperation."""

from __future__ import annotations

from collections.abc import Callable

import optuna
import pytest
from optuna.samplers import BaseSampler
from optuna.testing.pytest_samplers import (
    BasicSamplerTestCase,
    RelativeSamplerTestCase,
    SingleOnlySamplerTestCase,
)

from tuner.samplers import GASampler, HillClimbSampler, SamplerError, make_sampler

optuna.logging.set_verbosity(optuna.logging.WARNING)


class TestGAConformance(BasicSamplerTestCase, RelativeSamplerTestCase, SingleOnlySamplerTestCase):
    @pytest.fixture
    def sampler(self) -> Callable[[], BaseSampler]:
        return lambda: GASampler(population_size=4, seed=1)


class TestHillConformance(BasicSamplerTestCase, RelativeSamplerTestCase, SingleOnlySamplerTestCase):
    @pytest.fixture
    def sampler(self) -> Callable[[], BaseSampler]:
        return lambda: HillClimbSampler(seed=1)


def _sphere(trial: optuna.Trial) -> float:
    xs = [trial.suggest_float(f"w{i}", 1e-3, 1e3, log=True) for i in range(4)]
    return sum(
        (
            optuna.distributions.FloatDistribution(1e-3, 1e3, log=True).to_internal_repr(x)
            and (__import__("math").log10(x) - 1) ** 2
        )
        for x in xs
    )


@pytest.mark.parametrize(
    "factory", [lambda s: GASampler(population_size=8, seed=s), lambda s: HillClimbSampler(seed=s)]
)
def test_seeded_runs_are_reproducible(factory: Callable[[int], BaseSampler]) -> None:
    def run(seed: int) -> list[dict[str, float]]:
        study = optuna.create_study(sampler=factory(seed))
        study.optimize(_sphere, n_trials=40)
        return [t.params for t in study.trials]

    assert run(7) == run(7)
    assert run(7) != run(8)


@pytest.mark.parametrize(
    "factory", [lambda: GASampler(population_size=8, seed=3), lambda: HillClimbSampler(seed=3)]
)
def test_samplers_improve_on_random(factory: Callable[[], BaseSampler]) -> None:
    ours = optuna.create_study(sampler=factory())
    ours.optimize(_sphere, n_trials=150)
    rand = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=3))
    rand.optimize(_sphere, n_trials=150)
    assert ours.best_value < rand.best_value


def test_state_lives_in_the_storage(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A second sampler instance on the same storage continues the first one's climb."""
    url = f"sqlite:///{tmp_path / 's.db'}"
    a = optuna.create_study(storage=url, study_name="s", sampler=HillClimbSampler(seed=1))
    a.optimize(_sphere, n_trials=30)
    state_a = HillClimbSampler(seed=1).climb_state(a)
    b = optuna.load_study(storage=url, study_name="s", sampler=HillClimbSampler(seed=2))
    assert HillClimbSampler(seed=2).climb_state(b)[:3] == state_a[:3]
    b.optimize(_sphere, n_trials=10)
    assert len(b.trials) == 40
    ga = optuna.create_study(storage=url, study_name="g", sampler=GASampler(population_size=5))
    ga.optimize(_sphere, n_trials=20)
    other = GASampler(population_size=5)
    loaded = optuna.load_study(storage=url, study_name="g", sampler=other)
    assert [t.number for t in other.get_parent_population(loaded, 2)] == [
        t.number for t in GASampler(population_size=5).get_parent_population(ga, 2)
    ]


@pytest.mark.parametrize(
    ("name", "kw", "message"),
    [
        ("annealing", {}, "unknown sampler 'annealing'"),
        ("ga", {"n_objectives": 2}, "single-objective"),
        ("hill", {"n_objectives": 2}, "single-objective"),
        ("cmaes", {"n_objectives": 2}, "single-objective"),
    ],
)
def test_bad_sampler_requests(name: str, kw: dict[str, int], message: str) -> None:
    with pytest.raises(SamplerError, match=message):
        make_sampler(name, **kw)


@pytest.mark.parametrize("name", ["tpe", "cmaes", "gp", "nsga2", "qmc", "random", "ga", "hill"])
def test_every_sampler_runs(name: str) -> None:
    study = optuna.create_study(sampler=make_sampler(name, seed=0, population_size=4))
    study.optimize(_sphere, n_trials=12)
    assert len([t for t in study.trials if t.state.is_finished()]) == 12
