"""Tuner of sdre-tune: search spaces, objectives and samplers over the diagonal Q/R weights.

Knows Optuna and ``sim_core``, nothing of HTTP.

The names below are imported on first use (PEP 562), not with the package: importing
``tuner.candidate`` for a gains file must not import Optuna and SQLAlchemy (0.5 s of every
``sdre-tune simulate``; measured with ``python -X importtime``).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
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

#: Each public name and the module that defines it.
_WHERE = {
    "export_yaml": "tuner.export",
    "provenance": "tuner.export",
    "CandidateFailed": "tuner.objective",
    "ObjectiveSpec": "tuner.objective",
    "ObjectiveWeights": "tuner.objective",
    "SdreObjective": "tuner.objective",
    "GASampler": "tuner.samplers",
    "HillClimbSampler": "tuner.samplers",
    "SamplerError": "tuner.samplers",
    "make_sampler": "tuner.samplers",
    "SearchSpace": "tuner.space",
    "SearchSpaceError": "tuner.space",
    "SearchSpaceSpec": "tuner.space",
    "DEFAULT_STORAGE": "tuner.study",
    "StudySpec": "tuner.study",
    "TunerError": "tuner.study",
    "Tuning": "tuner.study",
    "best_trials": "tuner.study",
    "open_tuning": "tuner.study",
    "run_tuning": "tuner.study",
    "trial_gains": "tuner.study",
}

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


def __getattr__(name: str) -> Any:
    """A public name, imported from its module on first use."""
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module 'tuner' has no attribute {name!r}")
    value = getattr(importlib.import_module(where), name)
    globals()[name] = value
    return value
