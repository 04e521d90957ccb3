"""Our samplers through Optuna's own conformance suite, plus reproducibility and cooperation."""

from __future__ import annotations

from collections.abc import Callable

import optuna
import pytest
from optuna.samplers import BaseSampler
from optuna.testing.pytest_samplers import (
    BasicSamplerTestCase,
    MultiObjectiveSamplerTestCase,
    RelativeSamplerTestCase,
    SingleOnlySamplerTestCase,
)

from tuner.samplers import (
    GASampler,
    HillClimbSampler,
    SamplerError,
    SobolSampler,
    TrialSeeded,
    make_sampler,
)

optuna.logging.set_verbosity(optuna.logging.WARNING)


class TestGAConformance(BasicSamplerTestCase, RelativeSamplerTestCase, SingleOnlySamplerTestCase):
    @pytest.fixture
    def sampler(self) -> Callable[[], BaseSampler]:
        return lambda: GASampler(population_size=4, seed=1)


class TestHillConformance(BasicSamplerTestCase, RelativeSamplerTestCase, SingleOnlySamplerTestCase):
    @pytest.fixture
    def sampler(self) -> Callable[[], BaseSampler]:
        return lambda: HillClimbSampler(seed=1)


class TestSobolConformance(
    BasicSamplerTestCase, RelativeSamplerTestCase, MultiObjectiveSamplerTestCase
):
    @pytest.fixture
    def sampler(self) -> Callable[[], BaseSampler]:
        return lambda: SobolSampler(seed=1)


class TestTrialSeededConformance(
    BasicSamplerTestCase, RelativeSamplerTestCase, SingleOnlySamplerTestCase
):
    # Wrapping a sampler that samples relative from the first told trial (TPE and CMA-ES
    # start with independent draws, which the relative suite does not expect).
    @pytest.fixture
    def sampler(self) -> Callable[[], BaseSampler]:
        return lambda: TrialSeeded(lambda s: HillClimbSampler(seed=s), seed=1)


class TestTrialSeededMultiObjective(BasicSamplerTestCase, MultiObjectiveSamplerTestCase):
    @pytest.fixture
    def sampler(self) -> Callable[[], BaseSampler]:
        return lambda: TrialSeeded(lambda s: optuna.samplers.NSGAIISampler(seed=s), seed=1)


def _params(name: str, n_jobs_pattern: list[int]) -> list[dict[str, float]]:
    """The candidates of a seeded 14-trial study whose trials are asked in batches of the
    given sizes before any is told (as several workers would), as plain dicts."""
    study = optuna.create_study(sampler=make_sampler(name, seed=5, population_size=4))
    for k in n_jobs_pattern:
        trials = [study.ask() for _ in range(k)]
        for t in trials:
            study.tell(t, _sphere(t))
    return [t.params for t in study.trials]


@pytest.mark.parametrize("name", ["tpe", "cmaes", "gp", "nsga2", "qmc", "random", "ga", "hill"])
def test_a_seeded_sampler_draws_from_seed_and_trial_number(name: str) -> None:
    # Two fresh processes' worth of samplers: a study made twice from the seed is the same
    # trial for trial; trials asked together (two workers at once) never share a candidate.
    # (A genetic sampler's child may copy a parent, on one worker as on two: only the pairs
    # drawn at once are compared.)
    one = _params(name, [1] * 14)
    assert _params(name, [1] * 14) == one
    together = _params(name, [2] * 7)
    assert all(together[i] != together[i + 1] for i in range(0, 14, 2))


def test_trial_seeded_builds_one_sampler_per_trial_from_the_seed() -> None:
    seeds: list[int] = []

    def build(s: int) -> BaseSampler:
        seeds.append(s)
        return optuna.samplers.RandomSampler(seed=s)

    study = optuna.create_study(sampler=TrialSeeded(build, seed=9))
    study.optimize(_sphere, n_trials=3)
    again = TrialSeeded(build, seed=9)
    study2 = optuna.create_study(sampler=again)
    study2.optimize(_sphere, n_trials=3)
    assert seeds[:3] == seeds[3:] and len(set(seeds[:3])) == 3
    assert again._by_trial == {}  # each trial's sampler is let go at its tell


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
