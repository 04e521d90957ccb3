"""Export tuned gains to the YAML gains file, with provenance.

The file is the one ``sdre-tune simulate --gains FILE`` reads: ``Q`` and ``R`` at the top,
then one mapping per extra parameter group the study tuned (``tuner.candidate``; e.g.
``lag: {tau: 0.12}``), and a ``provenance`` block (study, trial, sampler, seed, scenarios,
values, metrics, sdre-tune version, time) that readers ignore.
"""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Mapping
from typing import Any

import optuna
from optuna.trial import FrozenTrial

from sim_core import dump_gains
from tuner import storage as st
from tuner.missions import flown_vehicle_label, mission_label
from tuner.study import best_of

try:
    from importlib.metadata import version

    VERSION = version("sdre-tune")
except Exception:  # a source tree that was never installed
    VERSION = "0+unknown"


def provenance(
    study: optuna.Study, trial: FrozenTrial, paper: FrozenTrial | None = None
) -> dict[str, Any]:
    """Where a trial's gains came from, as plain data. ``paper``: the study's paper trial, if
    the caller has it (else it is looked up among all the study's trials)."""
    if paper is None:
        paper = st.paper_trial(study.get_trials(deepcopy=False))
    spec = json.loads(study.user_attrs.get(st.STUDY_SPEC, "{}"))
    return provenance_of(study.study_name, spec, study.user_attrs, trial, paper)


def provenance_of(
    study_name: str,
    spec: dict[str, Any],
    attrs: Mapping[str, Any],
    trial: FrozenTrial,
    paper: FrozenTrial | None,
) -> dict[str, Any]:
    """``provenance`` from the study's name, spec and user attributes (its certifications),
    for a caller that has read them (the API: its stored spec, without loading the Optuna
    study)."""
    return {
        "study": study_name,
        "trial": trial.number,
        "sampler": spec.get("sampler"),
        "seed": spec.get("seed"),
        "scenarios": spec.get("scenarios"),
        "vehicle": flown_vehicle_label(spec),
        "missions": [mission_label(m) for m in spec.get("missions") or []],
        "objective": spec.get("objective", {}).get("kind"),
        "values": list(trial.values or []),
        "paper_values": list(paper.values) if paper is not None and paper.values else None,
        "metrics": trial.user_attrs.get(st.METRICS),
        "certification": attrs.get(st.certification_key(trial.number)),
        "sdre_tune_version": VERSION,
        "exported_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
    }


def export_yaml(
    study: optuna.Study, trial: FrozenTrial | None = None, *, paper: FrozenTrial | None = None
) -> str:
    """The gains file of ``trial`` (default: the best trial, single-objective studies);
    ``paper`` as in ``provenance``.

    Raises
    ------
    ValueError
        No completed trial to export (or a multi-objective study without ``trial``).
    """
    if trial is None:
        if len(study.directions) > 1:
            raise ValueError("a multi-objective study has a Pareto front: name the trial")
        best = best_of(study)
        if not best:
            raise ValueError(f"study {study.study_name!r} has no completed trial yet")
        trial = best[0]
    cand = st.trial_candidate(trial)
    return dump_gains(
        cand.gains, {**cand.groups_json(), "provenance": provenance(study, trial, paper)}
    )
