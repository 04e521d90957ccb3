"""A large study in seconds, for the tests of pages at scale.

``grow_study`` adds N finished trials to a study the service has run for real (its paper's
trial and best candidate stay the real ones): Optuna's rows are inserted in bulk through
Optuna's own table definitions (``study.add_trials`` takes ~18 ms a trial, 6 minutes for
20,000), and the service's summaries are written by the same ``api.summaries.record`` the
workers use. The added trials' weights are the paper trial's scaled at random and their
values are worse than the real best, so the study's best, counts and front stay known.
The benchmark ``benchmarks/study_scale.py`` builds studies through the real queue instead.
"""

from __future__ import annotations

import datetime as dt
import json
from typing import Any

import numpy as np
import optuna
import sqlalchemy as sa
from optuna.storages._rdb import models as om
from optuna.trial import TrialState

from api import summaries
from api.db import StudyRow, make_engine
from tuner import storage as st


def grow_study(url: str, study_id: int, n: int, *, seed: int = 0) -> dict[str, int]:
    """Add ``n`` finished trials to the (finished) study ``study_id``; returns the counts
    of the added trials by state."""
    rng = np.random.default_rng(seed)
    engine = make_engine(url)
    with engine.connect() as c:
        row = c.execute(sa.select(StudyRow).where(StudyRow.id == study_id)).one()
    storage = optuna.storages.RDBStorage(url)
    oid = storage.get_study_id_from_name(row.name)
    real = storage.get_all_trials(oid, deepcopy=False)
    paper = st.paper_trial(real)
    assert paper is not None and row.best_value is not None
    first = max(t.number for t in real) + 1
    dists = {
        k: optuna.distributions.distribution_to_json(d) for k, d in paper.distributions.items()
    }
    now = dt.datetime.now()
    states = rng.choice(3, size=n, p=[0.9, 0.07, 0.03])  # complete, pruned, failed
    names = [TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL]
    values = row.best_value * (1.05 + rng.lognormal(0.0, 1.0, size=n))
    scale = 10.0 ** rng.uniform(-1.0, 1.0, size=(n, 18))
    base = np.array(paper.user_attrs[st.Q] + paper.user_attrs[st.R])
    with engine.begin() as c:
        c.execute(
            sa.insert(om.TrialModel.__table__),
            [
                {
                    "number": first + i,
                    "study_id": oid,
                    "state": names[states[i]].name,
                    "datetime_start": now,
                    "datetime_complete": now,
                }
                for i in range(n)
            ],
        )
        ids = dict(
            c.execute(
                sa.select(om.TrialModel.number, om.TrialModel.trial_id).where(
                    om.TrialModel.study_id == oid, om.TrialModel.number >= first
                )
            ).all()
        )
        names_ = list(paper.params)
        lows = np.array([paper.distributions[k].low for k in names_])  # type: ignore[attr-defined]
        highs = np.array([paper.distributions[k].high for k in names_])  # type: ignore[attr-defined]
        cols = np.arange(len(names_)) % 18
        # Every added trial's parameters at once (a clip per value was a second of 20,000).
        pv = np.clip(np.array([paper.params[k] for k in names_]) * scale[:, cols], lows, highs)
        params, vals, attrs = [], [], []
        for i in range(n):
            tid = ids[first + i]
            w = base * scale[i]
            for k, name in enumerate(names_):
                params.append(
                    {
                        "trial_id": tid,
                        "param_name": name,
                        "param_value": float(pv[i, k]),
                        "distribution_json": dists[name],
                    }
                )
            a: dict[str, Any] = {st.Q: w[:12].tolist(), st.R: w[12:].tolist()}
            if states[i] == 0:
                vals.append(
                    {
                        "trial_id": tid,
                        "objective": 0,
                        "value": float(values[i]),
                        "value_type": "FINITE",
                    }
                )
            elif states[i] == 2:
                a[st.FAILURE] = "diverged (added by tests/bulk.py)"
            attrs += [
                {"trial_id": tid, "key": k, "value_json": json.dumps(v)} for k, v in a.items()
            ]
        c.execute(sa.insert(om.TrialParamModel.__table__), params)
        if vals:
            c.execute(sa.insert(om.TrialValueModel.__table__), vals)
        c.execute(sa.insert(om.TrialUserAttributeModel.__table__), attrs)
        counts = {"complete": 0, "pruned": 0, "fail": 0}
        for i in range(n):
            counted = ("complete", "pruned", "fail")[states[i]]
            counts[counted] += 1
            w = base * scale[i]
            # ``seq``: the study's ``n_done`` once this trial is counted, what ``record``
            # reads in a worker's transaction (here the row is raised once, below).
            summaries.record(
                c,
                study_id,
                first + i,
                counted=counted,
                values=[float(values[i])] if counted == "complete" else None,
                paper=False,
                weights=w.tolist(),
                seq=row.n_done + i + 1,
                # The row as a worker's update would have returned it (its best stays the
                # real one): one statement a trial instead of two.
                study=(row.best_trial, row.n_done + i + 1),
            )
        c.execute(
            sa.update(StudyRow)
            .where(StudyRow.id == study_id)
            .values(
                n_done=StudyRow.n_done + n,
                n_trials=StudyRow.n_trials + n,
                n_claimed=StudyRow.n_claimed + n,
                n_complete=StudyRow.n_complete + counts["complete"],
                n_pruned=StudyRow.n_pruned + counts["pruned"],
                n_failed=StudyRow.n_failed + counts["fail"],
            )
        )
    engine.dispose()
    return counts
