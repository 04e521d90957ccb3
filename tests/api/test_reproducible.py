"""Seeded studies through the real ``sdre-tune serve``: the same seeded spec gives the same
trials on one worker, for every sampler, and two workers never draw one candidate twice."""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path
from typing import Any

import optuna

from sdre_tune.local import LocalService, start_service

SAMPLERS = ["random", "tpe", "cmaes", "qmc", "nsga2", "ga", "hill"]
if importlib.util.find_spec("torch") is not None:
    SAMPLERS.append("gp")

#: A genetic sampler's child may copy a finished parent, on one worker as on two.
COPIES_PARENTS = {"ga", "nsga2"}


def _spec(name: str, sampler: str, n_trials: int) -> dict[str, Any]:
    return {
        "name": name,
        "scenarios": ["station"],
        "sampler": sampler,
        "n_trials": n_trials,
        "seed": 3,
        "duration": 3.0,
        "population_size": 4,
    }


def _run(server: LocalService, specs: list[dict[str, Any]], timeout: float = 300) -> None:
    ids = []
    for spec in specs:
        r = server.post("/api/v1/studies", json=spec)
        assert r.status_code == 201, r.text
        ids.append(r.json()["id"])
    deadline = time.monotonic() + timeout
    for sid in ids:
        while (s := server.get(f"/api/v1/studies/{sid}").json())["state"] != "completed":
            assert s["state"] not in ("failed", "cancelled"), s
            assert time.monotonic() < deadline, s
            time.sleep(0.3)


def _trials(db_url: str, name: str) -> list[optuna.trial.FrozenTrial]:
    study = optuna.load_study(study_name=name, storage=db_url)
    return sorted(study.get_trials(deepcopy=False), key=lambda t: t.number)


def test_one_worker_reproduces_a_seeded_study_for_every_sampler(tmp_path: Path) -> None:
    db_url = f"sqlite:///{tmp_path / 'repro.db'}"
    server = start_service(db_url, tmp_path, workers=1)
    try:
        _run(
            server,
            [_spec(f"{s}-{run}", s, 14) for s in SAMPLERS for run in ("a", "b")],
        )
    finally:
        server.stop()
    for s in SAMPLERS:
        a, b = _trials(db_url, f"{s}-a"), _trials(db_url, f"{s}-b")
        assert len(a) == len(b) == 14
        for ta, tb in zip(a, b, strict=True):
            assert (ta.params, ta.state, ta.values) == (tb.params, tb.state, tb.values), (
                s,
                ta.number,
            )
        # Not the paper's gains fourteen times over: the sampler drew.
        assert len({tuple(sorted(t.params.items())) for t in a}) > 7, s


def test_two_workers_never_draw_one_candidate_twice(tmp_path: Path) -> None:
    db_url = f"sqlite:///{tmp_path / 'two.db'}"
    server = start_service(db_url, tmp_path, workers=2)
    try:
        _run(server, [_spec(f"{s}-two", s, 16) for s in SAMPLERS])
    finally:
        server.stop()
    for s in SAMPLERS:
        trials = _trials(db_url, f"{s}-two")
        assert len(trials) == 16
        seen: dict[tuple[Any, ...], optuna.trial.FrozenTrial] = {}
        for t in trials:
            key = tuple(sorted(t.params.items()))
            twin = seen.setdefault(key, t)
            if twin is t:
                continue
            # The only repeat allowed: a genetic child copying a parent that had finished
            # before the child was asked (never two trials drawn at once from one stream).
            assert s in COPIES_PARENTS, (s, twin.number, t.number)
            assert twin.datetime_complete is not None and t.datetime_start is not None
            assert twin.datetime_complete <= t.datetime_start, (s, twin.number, t.number)
