"""Tuner of sdre-tune: search spaces, objectives and samplers over the diagonal Q/R weights.

Knows Optuna and ``sim_core``, nothing of HTTP.
"""

from tuner.export import export_yaml, provenance
from tuner.objective import CandidateFailed, ObjectiveSpec, ObjectiveWeights, SdreObjective
from tuner.samplers import GASampler, HillClimbSampler, SamplerError, make_sampler
from tuner.space import SearchSpace, SearchSpaceError, SearchSpaceSpec
from tuner.study import (
    DEFAULT_STORAGE,
    StudySpec,
    TunerError,
    Tuning,
    best_trials,
    open_tuning,
    run_tuning,
    trial_gains,
)

__all__ = [
    "DEFAULT_STORAGE",
    "CandidateFailed",
    "GASampler",
    "HillClimbSampler",
    "ObjectiveSpec",
    "ObjectiveWeights",
    "SamplerError",
    "SdreObjective",
    "SearchSpace",
    "SearchSpaceError",
    "SearchSpaceSpec",
    "StudySpec",
    "TunerError",
    "Tuning",
    "best_trials",
    "export_yaml",
    "make_sampler",
    "open_tuning",
    "provenance",
    "run_tuning",
    "trial_gains",
]
