"""``sdre-tune tune``: run or resume a study with a live progress bar, then report and export."""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import click
import optuna
from optuna.trial import FrozenTrial, TrialState
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from tuner import (
    DEFAULT_STORAGE,
    StudySpec,
    TunerError,
    best_trials,
    export_yaml,
    open_tuning,
    run_tuning,
)
from tuner import storage as st
from tuner.space import read_space_file


def run_tune_command(
    *,
    scenarios: list[str],
    missions: list[dict[str, Any]] | None = None,
    vehicle: str | dict[str, Any] | None = None,
    sampler: str,
    n_trials: int,
    seed: int | None,
    storage: str | None,
    study_name: str | None,
    jobs: int,
    objective: dict[str, Any],
    space_file: str | None,
    pruner: str,
    duration: float | None,
    export_file: str | None,
    progress: bool,
    fmt: str = "yaml",
    node: str = "sdre_controller",
    conditions: dict[str, Any] | None = None,
    groups: Sequence[str] = (),
    loop: dict[str, Any] | None = None,
    warm_start: str | None = None,
) -> None:
    """Validate, open (or resume), run, summarize and optionally export."""
    name = (
        study_name
        or f"{'+'.join(scenarios)}-{sampler}-{'s' + str(seed) if seed is not None else 'noseed'}"
    )
    spec = StudySpec.parse(
        {
            "name": name,
            "scenarios": scenarios,
            "missions": missions or [],
            "vehicle": vehicle,
            "sampler": sampler,
            "n_trials": n_trials,
            "seed": seed,
            "objective": objective,
            "space": read_space_file(space_file) if space_file else {},
            "pruner": pruner,
            "duration": duration,
            "conditions": conditions,
            "groups": list(groups),
            "loop": loop,
            "warm_start": warm_start,
        }
    )
    # Failed and pruned trials are recorded in the study and summarized below; Optuna's own
    # per-trial warnings (with tracebacks) would bury the progress.
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    url = storage or DEFAULT_STORAGE
    tuning = open_tuning(spec, url)
    done0 = len(tuning.finished_trials())
    err = Console(stderr=True)
    if done0:
        err.print(f"resuming study {name!r}: {done0} of {spec.n_trials} trials done")
    bar = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("best {task.fields[best]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=err,
        disable=not progress or not sys.stderr.isatty(),
    )
    task = bar.add_task(name, total=spec.n_trials, completed=done0, best="-")
    start = time.perf_counter()

    def on_trial(study: optuna.Study, trial: FrozenTrial) -> None:
        best = "-"
        if tuning.n_objectives == 1:
            with contextlib.suppress(ValueError):  # no completed trial yet
                best = f"{study.best_value:.4g}"
        else:
            best = f"{len(study.best_trials)} on the front"
        bar.update(task, completed=len(tuning.finished_trials()), best=best)
        if not bar.live.is_started and progress and trial.number % 10 == 0:
            err.print(f"{len(tuning.finished_trials())}/{spec.n_trials} trials, best {best}")

    with bar:
        run_tuning(tuning, n_jobs=jobs, callbacks=[on_trial])
    click.echo(_summary(tuning, time.perf_counter() - start, url))
    if export_file:
        try:
            text = export_yaml(tuning.study, fmt=fmt, node=node)
        except ValueError as exc:
            raise TunerError(str(exc)) from None
        Path(export_file).write_text(text, encoding="utf-8")
        click.echo(f"exported the best gains to {export_file}")


def _start_text(start: dict[str, Any] | None) -> str:
    """What a best trial that was an enqueued start was (``tuner.starts``), or ""."""
    if not start:
        return ""
    if start.get("kind") == "known-good":
        return f"; the known good start of {', '.join(start.get('groups', []))}"
    return f"; warm start: trial {start.get('trial')} of {start.get('study')}"


def _summary(tuning: Any, seconds: float, url: str) -> str:
    study = tuning.study
    trials = study.get_trials(deepcopy=False)
    states = {s: sum(t.state == s for t in trials) for s in TrialState}
    lines = [
        f"study {study.study_name} ({url}): {len(trials)} trials: "
        f"{states[TrialState.COMPLETE]} complete, {states[TrialState.PRUNED]} pruned, "
        f"{states[TrialState.FAIL]} failed; this run {seconds:.1f} s",
    ]
    paper = tuning.paper_trial()
    best = best_trials(tuning)
    # Trial 0 is the paper's gains on its scenarios, a mission's own baseline otherwise.
    base = "baseline" if tuning.spec.missions else "paper"
    if paper is not None:
        lines.append(f"  {base}'s gains: value {', '.join(f'{v:.4g}' for v in paper.values)}")
    if tuning.n_objectives == 1 and best:
        b = best[0]
        lines.append(
            f"  best: trial {b.number}, value {b.value:.4g}"
            + (f" ({b.value / paper.value:.1%} of the {base}'s)" if paper else "")
            + _start_text(b.user_attrs.get(st.START))
        )
        for sc, m in (b.user_attrs.get("metrics") or {}).items():
            e = m["max_error"]
            lines.append(
                f"    {sc}: max error x {e['x']:.4f}, y {e['y']:.4f}, z {e['z']:.4f} m, "
                f"psi {e['psi']:.4f} rad; energy {m['energy']:.4g}; "
                f"peak |tau| {max(m['peak_tau'][:3]):.0f} N"
            )
        lines.append("    Q = [" + ", ".join(f"{v:.4g}" for v in b.user_attrs["Q"]) + "]")
        lines.append("    R = [" + ", ".join(f"{v:.4g}" for v in b.user_attrs["R"]) + "]")
        for group, values in st.trial_groups(b.user_attrs).items():
            lines.append(f"    {group}: " + ", ".join(f"{k} = {v:.4g}" for k, v in values.items()))
    elif best:
        lines.append(f"  Pareto front: {len(best)} trials (error, energy relative to the paper):")
        for b in sorted(best, key=lambda t: t.values[0])[:10]:
            lines.append(f"    trial {b.number}: {b.values[0]:.4g}, {b.values[1]:.4g}")
    return "\n".join(lines)
