"""Our samplers (genetic, hill climbing, Sobol' QMC), the per-trial seeding of Optuna's
(``TrialSeeded``) and the factory of all the tuner's samplers.

Both work in Optuna's transformed search space: every parameter mapped to [0, 1], log-scaled
ones (all of the tuner's weights) in log space, integers and steps rounded back, categorical
choices one-hot. Both derive their state from the study's stored trials (and trial system
attributes under class-namespaced keys), never from the instance, so several worker processes
on one storage cooperate; both draw each trial's random numbers from (seed, trial number), so a
seeded study run by one worker is reproducible.
"""

from __future__ import annotations

import math
import warnings
from collections import OrderedDict
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import optuna
from optuna.distributions import BaseDistribution
from optuna.samplers import BaseGASampler, BaseSampler, RandomSampler
from optuna.search_space import IntersectionSearchSpace
from optuna.study import Study, StudyDirection
from optuna.trial import FrozenTrial, TrialState

from tuner.optuna_adapter import SearchSpaceTransform, cached_trials, storage_of, trial_id

#: Sampler names the tuner accepts.
SAMPLERS = ("tpe", "cmaes", "gp", "nsga2", "qmc", "random", "ga", "hill")

#: Samplers that cannot handle more than one objective.
SINGLE_OBJECTIVE_ONLY = ("cmaes", "ga", "hill")

#: Samplers told, by a constraint on each trial (``FAILED_CONSTRAINT``), which candidates
#: failed. Why TPE: it ranks every complete trial before every pruned one, so a candidate
#: scored with ``failure_value`` (complete for Optuna) counted as better than any pruned
#: candidate, and with few complete trials its "good" group filled with failures: measured
#: on 2026-12-21, a seeded robust study of ``spiral-path-nav`` (300 trials, K = 16, Wilcoxon
#: pruner) had 7 candidates that ran to the end, 145 pruned and 148 too stiff (scored 1000),
#: its best found at trial 23 and never bettered, while the nominal study's best scored 0.49
#: on the robust study's own conditions against the robust best's 0.78. An infeasible trial
#: ranks after the pruned ones. CMA-ES ignores constraints (and warns at each trial), our
#: samplers read values only, and NSGA-II studies are multi-objective (no failure_value).
FAILURE_CONSTRAINED = ("tpe",)

#: The constraint's name: 1 for a candidate that failed, 0 for one that ran (or was pruned).
FAILED_CONSTRAINT = "failed"


#: How many trials' samplers ``TrialSeeded`` keeps (a process runs one trial at a time; a
#: few more cover ``study.optimize``'s ask of the next trial before the last one's tell).
_KEPT_TRIALS = 8


class SamplerError(ValueError):
    """Unknown sampler, or one that cannot do what the study asks."""


def _single_objective(study: Study, who: str) -> None:
    if len(study.directions) > 1:
        raise ValueError(f"{who} supports single-objective studies only")


def _relative_space(space: IntersectionSearchSpace, study: Study) -> dict[str, BaseDistribution]:
    return {n: d for n, d in space.calculate(study).items() if not d.single()}


def _sign(study: Study) -> float:
    return 1.0 if study.direction == StudyDirection.MINIMIZE else -1.0


def _completed(study: Study) -> list[FrozenTrial]:
    return [
        t
        for t in cached_trials(study, states=(TrialState.COMPLETE,))
        if t.value is not None and math.isfinite(t.value)
    ]


class _Seeded:
    """Per-trial random streams: (seed, trial number), so a trial's draws do not depend on
    which worker made it or on the instance's history."""

    def __init__(self, seed: int | None) -> None:
        self._seed = seed if seed is not None else self._fresh()

    @staticmethod
    def _fresh() -> int:
        return int(np.random.default_rng().integers(0, 2**63))

    @property
    def seed(self) -> int:
        return self._seed

    def reseed(self) -> None:
        self._seed = self._fresh()

    def rng(self, trial: FrozenTrial, salt: int = 0) -> np.random.Generator:
        return np.random.default_rng([self._seed, trial.number, salt])


def trial_seed(seed: int, number: int) -> int:
    """The seed of one trial's draws: a hash of the study's seed and the trial number, so
    that trials draw independent streams whichever process runs them."""
    return int(np.random.SeedSequence([seed, number]).generate_state(1)[0])


class TrialSeeded(BaseSampler):
    """One of Optuna's samplers, made afresh for each trial with the seed
    ``trial_seed(seed, trial.number)``.

    Why: Optuna's samplers keep one random stream per process, started from the seed. Run
    by several processes, a seeded study draws the same candidates in each unless they are
    reseeded, and a reseed (``reseed_rng``) takes fresh entropy, so the study is then not
    reproducible even on one worker (measured: trial 1's ``q_phi`` was 8567, 5.38, 17824
    and 7.50 in four runs of one seeded random study through the service). Drawn afresh per
    trial, a trial's candidate depends only on the seed, its number and the stored history
    it reads: one worker reproduces a study exactly, and trials run at once by several
    workers draw different streams. Every sampler wrapped here keeps its own state in the
    study's storage (CMA-ES its optimizer, NSGA-II its generations), which is why a fresh
    instance per trial loses nothing.
    """

    def __init__(self, build: Callable[[int], BaseSampler], seed: int | None) -> None:
        self._build = build
        self._seed = seed if seed is not None else _Seeded._fresh()
        self._by_trial: OrderedDict[int, BaseSampler] = OrderedDict()

    def for_trial(self, trial: FrozenTrial) -> BaseSampler:
        """The sampler that draws ``trial`` (made on first use)."""
        sampler = self._by_trial.get(trial.number)
        if sampler is None:
            sampler = self._build(trial_seed(self._seed, trial.number))
            self._by_trial[trial.number] = sampler
            while len(self._by_trial) > _KEPT_TRIALS:
                self._by_trial.popitem(last=False)
        return sampler

    def reseed_rng(self) -> None:
        """A new base seed (only an unseeded study's processes need one: Optuna calls this
        for the threads of ``optimize(n_jobs > 1)``)."""
        self._seed = _Seeded._fresh()
        self._by_trial.clear()

    def before_trial(self, study: Study, trial: FrozenTrial) -> None:
        """Make this trial's sampler and let it prepare."""
        self.for_trial(trial).before_trial(study, trial)

    def infer_relative_search_space(
        self, study: Study, trial: FrozenTrial
    ) -> dict[str, BaseDistribution]:
        """This trial's sampler's relative space."""
        return self.for_trial(trial).infer_relative_search_space(study, trial)

    def sample_relative(
        self, study: Study, trial: FrozenTrial, search_space: dict[str, BaseDistribution]
    ) -> dict[str, Any]:
        """This trial's sampler's relative draw."""
        return self.for_trial(trial).sample_relative(study, trial, search_space)

    def sample_independent(
        self,
        study: Study,
        trial: FrozenTrial,
        param_name: str,
        param_distribution: BaseDistribution,
    ) -> Any:
        """This trial's sampler's independent draw."""
        return self.for_trial(trial).sample_independent(
            study, trial, param_name, param_distribution
        )

    def after_trial(
        self,
        study: Study,
        trial: FrozenTrial,
        state: TrialState,
        values: Sequence[float] | None,
    ) -> None:
        """Let this trial's sampler finish, then forget it."""
        self.for_trial(trial).after_trial(study, trial, state, values)
        self._by_trial.pop(trial.number, None)


def _untransform(trans: SearchSpaceTransform, point: np.ndarray) -> dict[str, Any]:
    params = trans.untransform(np.clip(point, 0.0, 1.0))
    # Python scalars, as Optuna's samplers return.
    return {k: (v.item() if isinstance(v, np.generic) else v) for k, v in params.items()}


class _StoredStateSampler(BaseSampler):
    """What both our samplers share: per-trial random streams, the intersection search space,
    random independent sampling, and refusing multi-objective studies."""

    _who = "sampler"

    def _init_streams(self, seed: int | None) -> None:
        self._streams = _Seeded(seed)
        self._random = RandomSampler(seed=seed)
        self._space = IntersectionSearchSpace()

    def reseed_rng(self) -> None:
        """New random streams (Optuna calls this for parallel workers)."""
        self._streams.reseed()
        self._random.reseed_rng()

    def _scaled(
        self, search_space: dict[str, BaseDistribution], trial: FrozenTrial
    ) -> tuple[SearchSpaceTransform, np.random.Generator]:
        """The [0, 1]-scaled (log) space of search_space, and this trial's random stream."""
        trans = SearchSpaceTransform(
            search_space, transform_log=True, transform_step=True, transform_0_1=True
        )
        return trans, self._streams.rng(trial)

    def infer_relative_search_space(
        self, study: Study, trial: FrozenTrial
    ) -> dict[str, BaseDistribution]:
        """The parameters every completed trial has, excluding single-valued ones."""
        _single_objective(study, self._who)
        return _relative_space(self._space, study)

    def sample_independent(
        self,
        study: Study,
        trial: FrozenTrial,
        param_name: str,
        param_distribution: BaseDistribution,
    ) -> Any:
        """Parameters outside the relative space: uniformly at random."""
        _single_objective(study, self._who)
        return self._random.sample_independent(study, trial, param_name, param_distribution)


class GASampler(_StoredStateSampler, BaseGASampler):
    """Genetic algorithm on the (log-)weights: tournament selection, SBX or blend crossover,
    Gaussian mutation, elitism.

    Generation g's parents are the best ``population_size`` trials of generation g-1 and of
    generation g-1's parents (so the best ever found survives). Generation 0 is random (plus
    any enqueued trial, such as the paper's gains).

    Parameters
    ----------
    population_size : int
    tournament_size : int
    crossover : {"sbx", "blend"}
    sbx_eta : float
        Distribution index of simulated binary crossover (larger: children nearer parents).
    blend_alpha : float
        BLX-alpha extension of the parents' interval.
    mutation_prob : float, optional
        Per-gene mutation probability; default 1 / number of genes.
    mutation_sigma : float
        Standard deviation of the Gaussian mutation in the [0, 1]-scaled space.
    seed : int, optional
    """

    _who = "GASampler"

    def __init__(
        self,
        *,
        population_size: int = 24,
        tournament_size: int = 3,
        crossover: str = "sbx",
        sbx_eta: float = 15.0,
        blend_alpha: float = 0.5,
        mutation_prob: float | None = None,
        mutation_sigma: float = 0.08,
        seed: int | None = None,
    ) -> None:
        if population_size < 2:
            raise SamplerError("population_size must be at least 2")
        if crossover not in ("sbx", "blend"):
            raise SamplerError("crossover must be 'sbx' or 'blend'")
        if tournament_size < 1:
            raise SamplerError("tournament_size must be at least 1")
        super().__init__(population_size=population_size)
        self._tournament = tournament_size
        self._crossover = crossover
        self._eta = sbx_eta
        self._alpha = blend_alpha
        self._pm = mutation_prob
        self._sigma = mutation_sigma
        self._init_streams(seed)

    def select_parent(self, study: Study, generation: int) -> list[FrozenTrial]:
        """Elitist selection: best of generation - 1 and of its parents."""
        pool = {t.number: t for t in self.get_population(study, generation - 1)}
        for t in self.get_parent_population(study, generation - 1):
            pool.setdefault(t.number, t)
        ranked = sorted(
            (t for t in pool.values() if t.value is not None and math.isfinite(t.value)),
            key=lambda t: _sign(study) * float(t.value),  # type: ignore[arg-type]
        )
        assert self.population_size is not None
        return ranked[: self.population_size]

    def sample_relative(
        self, study: Study, trial: FrozenTrial, search_space: dict[str, BaseDistribution]
    ) -> dict[str, Any]:
        """A child of two tournament winners, or a random point in generation 0."""
        _single_objective(study, self._who)
        if not search_space:
            return {}
        trans, rng = self._scaled(search_space, trial)
        generation = self.get_trial_generation(study, trial)
        parents = [
            p
            for p in self.get_parent_population(study, generation)
            if all(n in p.params for n in search_space)
        ]
        if len(parents) < 2:
            return _untransform(trans, np.asarray(rng.uniform(0.0, 1.0, trans.bounds.shape[0])))
        sign = _sign(study)

        def tournament() -> FrozenTrial:
            picks = rng.choice(
                len(parents), size=min(self._tournament, len(parents)), replace=False
            )
            # Parents are complete trials: their value is a float.
            return min((parents[int(i)] for i in picks), key=lambda t: sign * (t.value or 0.0))

        p1 = trans.transform({n: tournament().params[n] for n in search_space})
        p2 = trans.transform({n: tournament().params[n] for n in search_space})
        child = self._cross(p1, p2, rng)
        pm = self._pm if self._pm is not None else 1.0 / child.size
        mutate = rng.random(child.size) < pm
        child = child + mutate * rng.normal(0.0, self._sigma, child.size)
        return _untransform(trans, child)

    def _cross(self, a: np.ndarray, b: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if self._crossover == "blend":
            lo, hi = np.minimum(a, b), np.maximum(a, b)
            ext = self._alpha * (hi - lo)
            return np.asarray(rng.uniform(lo - ext, hi + ext))
        # Simulated binary crossover (Deb and Agrawal), one child, each gene with p = 0.5.
        u = rng.random(a.size)
        beta = np.where(
            u <= 0.5, (2 * u) ** (1 / (self._eta + 1)), (1 / (2 * (1 - u))) ** (1 / (self._eta + 1))
        )
        c1 = 0.5 * ((1 + beta) * a + (1 - beta) * b)
        c2 = 0.5 * ((1 - beta) * a + (1 + beta) * b)
        pick = rng.random(a.size) < 0.5
        swap = rng.random(a.size) < 0.5
        child = np.where(swap, c2, c1)
        return np.asarray(np.where(pick, child, a))


class HillClimbSampler(_StoredStateSampler):
    """Stochastic hill climbing in the [0, 1]-scaled (log) space with adaptive step size and
    random restarts.

    Each trial perturbs the incumbent (the best trial of the current climb) by a Gaussian step
    of size sigma. Sigma follows the 1/5th success rule, replayed from the climb's stored
    trials: times ``grow`` after an improvement, times ``grow ** -0.25`` after a failure.
    When sigma falls below ``sigma_min`` or ``patience`` trials in a row fail, a new climb
    starts from a random point. The climb number and sigma are stored on each trial.

    Parameters
    ----------
    sigma0 : float
        Initial step size in the scaled space (1.0 spans a parameter's whole range).
    sigma_min, sigma_max : float
    grow : float
    patience : int
    seed : int, optional
    """

    _who = "HillClimbSampler"
    _EPOCH_KEY = "HillClimbSampler:climb"
    _SIGMA_KEY = "HillClimbSampler:sigma"

    def __init__(
        self,
        *,
        sigma0: float = 0.1,
        sigma_min: float = 2e-3,
        sigma_max: float = 0.5,
        grow: float = 1.5,
        patience: int = 40,
        seed: int | None = None,
    ) -> None:
        if not 0 < sigma_min < sigma0 <= sigma_max:
            raise SamplerError("need 0 < sigma_min < sigma0 <= sigma_max")
        if grow <= 1.0 or patience < 1:
            raise SamplerError("need grow > 1 and patience >= 1")
        self._sigma0, self._smin, self._smax = sigma0, sigma_min, sigma_max
        self._grow, self._patience = grow, patience
        self._init_streams(seed)

    def climb_state(self, study: Study) -> tuple[int, FrozenTrial | None, float, bool]:
        """(climb number, incumbent, sigma, restart due) replayed from the stored trials."""
        trials = cached_trials(study)
        climb = max((int(t.system_attrs.get(self._EPOCH_KEY, 0)) for t in trials), default=0)
        sign = _sign(study)
        members = [
            t for t in _completed(study) if int(t.system_attrs.get(self._EPOCH_KEY, 0)) == climb
        ]
        members.sort(key=lambda t: t.number)
        best: FrozenTrial | None = None
        sigma, fails = self._sigma0, 0
        for t in members:
            v = sign * float(t.value)  # type: ignore[arg-type]
            if best is None:
                best = t
                continue
            if v < sign * float(best.value):  # type: ignore[arg-type]
                best, sigma, fails = t, min(sigma * self._grow, self._smax), 0
            else:
                sigma, fails = sigma * self._grow**-0.25, fails + 1
        restart = best is not None and (sigma < self._smin or fails >= self._patience)
        return climb, best, sigma, restart

    def sample_relative(
        self, study: Study, trial: FrozenTrial, search_space: dict[str, BaseDistribution]
    ) -> dict[str, Any]:
        """A Gaussian step from the incumbent, or a random point when a climb (re)starts."""
        _single_objective(study, self._who)
        if not search_space:
            return {}
        trans, rng = self._scaled(search_space, trial)
        climb, best, sigma, restart = self.climb_state(study)
        storage, tid = storage_of(study), trial_id(trial)
        if best is None or restart or not all(n in best.params for n in search_space):
            climb = climb + 1 if restart else climb
            storage.set_trial_system_attr(tid, self._EPOCH_KEY, climb)
            storage.set_trial_system_attr(tid, self._SIGMA_KEY, self._sigma0)
            return _untransform(trans, np.asarray(rng.uniform(0.0, 1.0, trans.bounds.shape[0])))
        storage.set_trial_system_attr(tid, self._EPOCH_KEY, climb)
        storage.set_trial_system_attr(tid, self._SIGMA_KEY, sigma)
        center = trans.transform({n: best.params[n] for n in search_space})
        step = rng.normal(0.0, sigma, center.size)
        point = center + step
        # Reflect at the box so that the step size is not lost against a bound.
        point = np.where(point < 0, -point, point)
        point = np.where(point > 1, 2 - point, point)
        return _untransform(trans, point)


class SobolSampler(BaseSampler):
    """Quasi-Monte Carlo: trial n takes point n of a scrambled Sobol' sequence over the
    [0, 1]-scaled (log) space, scrambled by the seed.

    Why our own rather than Optuna's ``QMCSampler``: that one numbers its points by a
    counter in the study's attributes that it reads and then writes, so two workers asking
    at once can take the same point (its own comment says so). The trial number is unique
    in the storage: each point is drawn once, and the same seed gives the same sequence on
    any number of workers. Parameters outside the relative space (those of the first
    trials) are drawn at random from (seed, trial number).
    """

    def __init__(self, *, seed: int | None = None) -> None:
        self._streams = _Seeded(seed)
        self._space = IntersectionSearchSpace()
        self._engines: dict[int, Any] = {}  # scipy.stats.qmc.Sobol by dimension

    def reseed_rng(self) -> None:
        """A new scramble (only for an unseeded study)."""
        self._streams.reseed()
        self._engines.clear()

    def infer_relative_search_space(
        self, study: Study, trial: FrozenTrial
    ) -> dict[str, BaseDistribution]:
        """The parameters every completed trial has, excluding single-valued ones."""
        return _relative_space(self._space, study)

    def sample_relative(
        self, study: Study, trial: FrozenTrial, search_space: dict[str, BaseDistribution]
    ) -> dict[str, Any]:
        """Point ``trial.number`` of the sequence."""
        if not search_space:
            return {}
        trans = SearchSpaceTransform(
            search_space, transform_log=True, transform_step=True, transform_0_1=True
        )
        d = trans.bounds.shape[0]
        engine = self._engines.get(d)
        if engine is None:
            # scipy.stats on first use: importing it costs every process 0.3 s (measured
            # with -X importtime), a third of the command line's start.
            from scipy.stats import qmc

            seed = trial_seed(self._streams.seed, d)
            engine = self._engines[d] = qmc.Sobol(d, scramble=True, seed=seed)
        engine.reset()
        engine.fast_forward(trial.number)
        return _untransform(trans, engine.random(1)[0])

    def sample_independent(
        self,
        study: Study,
        trial: FrozenTrial,
        param_name: str,
        param_distribution: BaseDistribution,
    ) -> Any:
        """Parameters outside the relative space: at random, from (seed, trial number)."""
        sampler = RandomSampler(seed=trial_seed(self._streams.seed, trial.number))
        return sampler.sample_independent(study, trial, param_name, param_distribution)


def make_sampler(
    name: str,
    *,
    seed: int | None = None,
    n_objectives: int = 1,
    population_size: int | None = None,
    source_trials: list[FrozenTrial] | None = None,
) -> BaseSampler:
    """A sampler by name; raises SamplerError for unknown names or impossible combinations.

    Every sampler draws a trial's candidate from (``seed``, the trial number) and the stored
    history: ours (ga, hill, qmc) by design, Optuna's through ``TrialSeeded``.
    ``source_trials``: a warm start's carried candidates, CMA-ES's prior (``tuner.starts``;
    the other samplers learn from the enqueued trials instead)."""
    if name not in SAMPLERS:
        raise SamplerError(f"unknown sampler {name!r} (known: {', '.join(SAMPLERS)})")
    if n_objectives > 1 and name in SINGLE_OBJECTIVE_ONLY:
        raise SamplerError(
            f"sampler {name!r} is single-objective; use nsga2, tpe, gp, qmc "
            "or random for a multi-objective study"
        )
    if name == "ga":
        return GASampler(seed=seed, population_size=population_size or 24)
    if name == "hill":
        return HillClimbSampler(seed=seed)
    if name == "qmc":
        return SobolSampler(seed=seed)
    if name == "gp":
        try:
            import torch  # noqa: F401  (GPSampler imports it late, mid-study)
        except ImportError:
            raise SamplerError(
                "the gp sampler needs PyTorch (pip install 'sdre-tune[gp]')"
            ) from None
    return TrialSeeded(lambda s: _optuna_sampler(name, s, population_size, source_trials), seed)


def _optuna_sampler(
    name: str,
    seed: int,
    population_size: int | None,
    source_trials: list[FrozenTrial] | None = None,
) -> BaseSampler:
    """One of Optuna's samplers, as the tuner configures it."""
    s = optuna.samplers
    if name == "tpe":
        return s.TPESampler(seed=seed, multivariate=True, constant_liar=True)
    if name == "cmaes":
        with warnings.catch_warnings():
            # source_trials is "experimental" in Optuna 5.1; its use is ours to choose.
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            return s.CmaEsSampler(
                seed=seed, warn_independent_sampling=False, source_trials=source_trials
            )
    if name == "gp":
        return s.GPSampler(seed=seed)
    if name == "nsga2":
        return s.NSGAIISampler(seed=seed, population_size=population_size or 24)
    return s.RandomSampler(seed=seed)


def sampler_names() -> Sequence[str]:
    """The accepted sampler names."""
    return SAMPLERS
