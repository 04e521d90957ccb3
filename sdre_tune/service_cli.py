"""The service's commands: ``serve``, ``worker`` and ``studies ...`` (a REST client).

``studies`` talks to a running service (``--url``, default ``SDRE_TUNE_URL`` or
http://127.0.0.1:8000) so that nobody has to hand-write curl; every command takes
``--json`` for the raw answer.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import os
from pathlib import Path
from typing import Any

import click

from api.client import Client
from api.settings import Settings
from sdre_tune.export_options import export_format_options
from sdre_tune.mission_options import mission_options, spec_fields, warm_start_option
from sdre_tune.objective_options import objective_from_options, objective_options
from sdre_tune.robust_options import conditions_from_options, robust_options

_db_option = click.option(
    "--db",
    "db_url",
    default=None,
    show_default="SDRE_TUNE_DB or sqlite:///sdre-tune.db",
    metavar="URL",
    help="Database URL (our tables and Optuna's storage): a SQLite file or PostgreSQL.",
)
_lease_option = click.option(
    "--lease",
    type=click.FloatRange(min=1.0, max=3600.0),
    default=None,
    metavar="S",
    help="Seconds after which a silent worker's trial is taken back "
    "(default SDRE_TUNE_LEASE_SECONDS or 60).",
)
_url_option = click.option(
    "--url",
    default=None,
    metavar="URL",
    help="The service (default SDRE_TUNE_URL or http://127.0.0.1:8000).",
)
_json_option = click.option("--json", "as_json", is_flag=True, help="Print the raw JSON.")


def _settings(**options: Any) -> Settings:
    """The settings from the environment, the command line's options winning; the database
    URL is checked too (a bad one is a one-line error, before anything starts)."""
    from api.db import check_url

    settings = Settings.from_env(**options)
    check_url(settings.db_url)
    return settings


def _client(url: str | None) -> Client:
    """A client of the service at ``url`` (default ``SDRE_TUNE_URL``), with the token."""
    return Client.from_settings(Settings.from_env(service_url=url))


def _setup_logging() -> None:
    """Log INFO to stderr."""
    import logging

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    # Alembic narrates every plugin and migration step at INFO; only problems matter here.
    logging.getLogger("alembic").setLevel(logging.WARNING)


def register(cli: click.Group) -> None:
    """Add the service's commands to the ``sdre-tune`` group."""
    cli.add_command(serve_cmd)
    cli.add_command(worker_cmd)
    cli.add_command(studies)


@click.command("serve")
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to bind.")
@click.option(
    "--port", type=click.IntRange(1, 65535), default=8000, show_default=True, help="TCP port."
)
@click.option(
    "--workers",
    type=click.IntRange(0, 256),
    default=None,
    help="Worker processes (default: one per core; 0 for an API-only server).",
)
@_db_option
@_lease_option
def serve_cmd(
    host: str, port: int, workers: int | None, db_url: str | None, lease: float | None
) -> None:
    """Run the REST API (docs at /docs) and the worker processes on one database."""
    from api.serve import serve

    settings = _settings(db_url=db_url, lease=lease)
    _setup_logging()
    serve(settings, host, port, workers)


@click.command("worker")
@_db_option
@_lease_option
@click.option(
    "--max-trials", type=click.IntRange(min=1), default=None, help="Exit after this many trials."
)
@click.option("--exit-when-idle", is_flag=True, help="Exit when no study has work left.")
@click.option(
    "--parent-pid",
    type=click.IntRange(min=1),
    default=None,
    hidden=True,  # set by ``serve`` for the workers it starts
    help="Stop when this process (the serve that started the worker) is gone.",
)
@click.option(
    "--nice",
    type=click.IntRange(0, 19),
    default=None,
    help="Niceness to run at, so the API and other work on the machine come first "
    "(default SDRE_TUNE_WORKER_NICE or 10).",
)
@click.option(
    "--idle/--no-idle",
    default=None,
    help="Run under Linux's SCHED_IDLE policy: any other process that wakes takes the core "
    "at once (default SDRE_TUNE_WORKER_IDLE or on).",
)
def worker_cmd(
    db_url: str | None,
    lease: float | None,
    max_trials: int | None,
    exit_when_idle: bool,
    parent_pid: int | None,
    nice: int | None,
    idle: bool | None,
) -> None:
    """Run one worker alone, on any machine that reaches the database."""
    import optuna

    from api.worker import Worker

    settings = _settings(
        db_url=db_url, lease=lease, parent_pid=parent_pid, worker_nice=nice, worker_idle=idle
    )
    _setup_logging()
    _renice(settings.worker_nice)
    if settings.worker_idle:
        _idle_policy()
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    w = Worker(settings.db_url, lease=settings.lease, parent_pid=settings.parent_pid)
    w.install_signal_handlers()
    n = w.run(max_trials=max_trials, exit_when_idle=exit_when_idle)
    click.echo(f"worker {w.id}: {n} trials", err=True)


def _renice(target: int) -> None:
    """Raise this process's niceness to ``target`` (never lower it: that needs privileges)."""
    if hasattr(os, "nice"):
        current = os.nice(0)
        if target > current:
            os.nice(target - current)


def _idle_policy() -> None:
    """Put this process under ``SCHED_IDLE`` where the platform has it (Linux); a
    platform or sandbox that refuses leaves the process as it was (its niceness still
    holds)."""
    if hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_IDLE"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))


@click.group("studies")
def studies() -> None:
    """List, create, follow, cancel and export studies of a running service."""


def _print(data: Any, as_json: bool, text: str) -> None:
    click.echo(json.dumps(data, indent=2) if as_json else text)


def _fmt(v: float | None, spec: str = ".4g") -> str:
    return "-" if v is None else format(v, spec)


def _duration(s: float | None) -> str:
    if s is None:
        return "-"
    return str(dt.timedelta(seconds=round(s)))


@studies.command("list")
@_url_option
@click.option("--state", default=None, help="Only studies in this state.")
@click.option("--limit", type=click.IntRange(1, 500), default=50, show_default=True)
@_json_option
def list_cmd(url: str | None, state: str | None, limit: int, as_json: bool) -> None:
    """Studies, newest first."""
    params: dict[str, Any] = {"limit": limit}
    if state:
        params["state"] = state
    page = _client(url).json("GET", "/studies", params=params)
    lines = [f"{'id':>4}  {'name':<28} {'state':<10} {'sampler':<7} {'trials':>11}  best"]
    for s in page["items"]:
        lines.append(
            f"{s['id']:>4}  {s['name'][:28]:<28} {s['state']:<10} {s['sampler']:<7} "
            f"{s['n_done']:>5}/{s['n_trials']:<5}  {_fmt(s['best_value'])}"
        )
    lines.append(f"({len(page['items'])} of {page['total']})")
    _print(page, as_json, "\n".join(lines))


@studies.command("show")
@click.argument("study_id", type=int)
@_url_option
@_json_option
def show_cmd(study_id: int, url: str | None, as_json: bool) -> None:
    """One study: progress, best value against the paper's."""
    s = _client(url).json("GET", f"/studies/{study_id}")
    text = "\n".join(
        [
            f"study {s['id']} {s['name']}: {s['state']}",
            f"  scenarios {', '.join(s['scenarios'])}; sampler {s['sampler']}; "
            f"objective {s['objective']}; seed {s['seed']}",
            f"  trials {s['n_done']}/{s['n_trials']} (complete {s['n_complete']}, pruned "
            f"{s['n_pruned']}, failed {s['n_failed']}, running {s['n_running']}, lost "
            f"{s['n_lost']})",
            f"  best {_fmt(s['best_value'])} (trial {s['best_trial']}); "
            f"{'baseline' if s['missions'] else 'paper'}'s gains "
            f"{_fmt(s['paper_value'])}; improvement x{_fmt(s['improvement'], '.3g')}",
            f"  elapsed {_duration(s['elapsed_s'])}; ETA {_duration(s['eta_s'])}",
        ]
        + ([f"  error: {s['error']}"] if s["error"] else [])
    )
    _print(s, as_json, text)


@studies.command("create")
@click.option("--name", required=True, help="Study name (letters, digits, '.', '_', '-').")
@click.option("--scenario", "scenarios", default="", metavar="NAME[,NAME...]")
@mission_options
@click.option("--sampler", default="tpe", show_default=True)
@click.option("--trials", "n_trials", type=int, default=100, show_default=True)
@click.option("--seed", type=int, default=None)
@click.option("--objective", type=click.Choice(["scalar", "multi"]), default="scalar")
@objective_options
@click.option("--duration", type=float, default=None, metavar="S")
@click.option("--space", "space_file", metavar="FILE.yaml", help="Search space file.")
@click.option(
    "--pruner",
    type=click.Choice(["median", "halving", "wilcoxon", "none"]),
    default="median",
    show_default=True,
)
@click.option(
    "--group", "groups", multiple=True, metavar="NAME", help="Also tune this parameter group."
)
@warm_start_option
@robust_options
@_url_option
@_json_option
def create_cmd(
    name: str,
    scenarios: str,
    sampler: str,
    n_trials: int,
    seed: int | None,
    objective: str,
    duration: float | None,
    space_file: str | None,
    pruner: str,
    groups: tuple[str, ...],
    url: str | None,
    as_json: bool,
    **robust: Any,
) -> None:
    """Queue a study on the service."""
    from tuner.space import read_space_file
    from tuner.study import StudySpec

    names = [s.strip() for s in scenarios.split(",") if s.strip()]
    objective_spec = objective_from_options(objective, robust)
    body: dict[str, Any] = {
        "name": name,
        **spec_fields(robust, names),
        "sampler": sampler,
        "n_trials": n_trials,
        "seed": seed,
        "objective": objective_spec,
        "pruner": pruner,
    }
    conditions = conditions_from_options(robust)
    if conditions is not None:
        body["conditions"] = conditions
    if duration is not None:
        body["duration"] = duration
    if space_file:
        body["space"] = read_space_file(space_file)
    if groups:
        body["groups"] = list(groups)
    warm = robust.pop("warm_start", None)
    if warm is not None:
        body["warm_start"] = warm
    # Checked here first, as the service will: a bad value (NaN from a YAML file, say) is a
    # one-line error before anything is sent; what is sent is the validated spec.
    spec = StudySpec.parse(body)
    s = _client(url).json("POST", "/studies", json=spec.model_dump(mode="json"))
    _print(s, as_json, f"queued study {s['id']} {s['name']} ({s['n_trials']} trials)")


@studies.command("cancel")
@click.argument("study_id", type=int)
@_url_option
@_json_option
def cancel_cmd(study_id: int, url: str | None, as_json: bool) -> None:
    """Cancel a queued or running study."""
    s = _client(url).json("POST", f"/studies/{study_id}/cancel")
    _print(s, as_json, f"study {s['id']} {s['name']}: {s['state']}")


@studies.command("best")
@click.argument("study_id", type=int)
@_url_option
@_json_option
def best_cmd(study_id: int, url: str | None, as_json: bool) -> None:
    """The best gains of a study."""
    b = _client(url).json("GET", f"/studies/{study_id}/best")
    text = "\n".join(
        [
            f"study {b['study']} trial {b['trial']}: value {_fmt(b['value'])} "
            f"(paper {_fmt((b['paper_values'] or [None])[0])})",
            "  Q = diag(" + " ".join(f"{q:.3g}" for q in b["Q"]) + ")",
            "  R = diag(" + " ".join(f"{r:.3g}" for r in b["R"]) + ")",
        ]
    )
    _print(b, as_json, text)


@studies.command("export")
@click.argument("study_id", type=int)
@click.option("-o", "--output", metavar="FILE", help="Write here (default: stdout).")
@click.option("--trial", type=int, default=None, help="A trial other than the best.")
@export_format_options
@_url_option
def export_cmd(
    study_id: int, output: str | None, trial: int | None, fmt: str, node: str, url: str | None
) -> None:
    """The tuned gains as a file: the YAML ``sdre-tune simulate --gains`` reads (default), a
    ROS 2 parameters file, or JSON (``--format``)."""
    params: dict[str, Any] = {"format": fmt, "node": node}
    if trial is not None:
        params["trial"] = trial
    text = _client(url).request("GET", f"/studies/{study_id}/export", params=params).text
    if output:
        Path(output).write_text(text)
        click.echo(f"wrote {output}", err=True)
    else:
        click.echo(text, nl=False)


#: How often a followed job is polled, s.
JOB_POLL = 0.5
#: How many times a submission told 429 is tried again (after its Retry-After each time).
JOB_RETRIES = 20


def submit_job(client: Client, path: str, body: dict[str, Any]) -> dict[str, Any]:
    """POST a job (a 202); told 429, wait the Retry-After it gives and try again."""
    from api.client import ClientError

    for attempt in range(JOB_RETRIES + 1):
        try:
            r = client.request("POST", path, json=body)
        except ClientError as exc:
            if exc.status != 429 or attempt == JOB_RETRIES:
                raise
            wait = exc.retry_after or 2.0
            click.echo(f"the service's queue is full; trying again in {wait:g} s", err=True)
            import time

            time.sleep(wait)
            continue
        job: dict[str, Any] = r.json()
        if r.status_code != 202:  # answered at once (an inline simulation)
            return {"state": "completed", "result": job, "url": None}
        return job
    raise AssertionError("unreachable")


def follow_job(client: Client, job: dict[str, Any], *, quiet: bool = False) -> dict[str, Any]:
    """Poll a job until it ends, with a progress bar on stderr (none with ``quiet`` or when
    stderr is not a terminal); its result, or a ClientError naming why it did not complete."""
    import time

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from api.client import ClientError

    if job.get("url") is None:
        return job["result"]  # type: ignore[no-any-return]
    path = job["url"].removeprefix("/api/v1")
    console = Console(stderr=True)
    show = not quiet and console.is_terminal
    with Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        disable=not show,
        transient=True,
    ) as bar:
        task = bar.add_task(f"job {job['id']} ({job['kind']})", total=job["progress"]["total"])
        while job["state"] in ("queued", "running"):
            time.sleep(JOB_POLL)
            job = client.json("GET", path)
            bar.update(
                task,
                completed=job["progress"]["done"],
                description=f"job {job['id']} {job['state']}",
            )
    if job["state"] != "completed":
        why = f": {job['error']}" if job.get("error") else ""
        raise ClientError(f"job {job['id']} {job['state']}{why}")
    if not show and not quiet:
        click.echo(f"job {job['id']} completed", err=True)
    return job["result"]  # type: ignore[no-any-return]


@studies.command("certify")
@click.argument("study_id", type=int)
@click.argument("trial", type=int)
@click.option("--conditions", "n", type=int, default=100, show_default=True)
@click.option("--seed", type=int, default=None, help="Default: the study's seed + 1.")
@click.option(
    "--spec", "spec_text", metavar="METRIC<=LIMIT,...", help="e.g. position<=0.03,yaw<=0.03"
)
@click.option("--no-wait", is_flag=True, help="Print the job and return at once.")
@_url_option
@_json_option
def certify_study_cmd(
    study_id: int,
    trial: int,
    n: int,
    seed: int | None,
    spec_text: str | None,
    no_wait: bool,
    url: str | None,
    as_json: bool,
) -> None:
    """Certify a trial of a study on held-out conditions, as a job the service's workers run
    (a progress bar follows it); the report is stored with the trial."""
    from sdre_tune.reports import certification_text
    from tuner.certify import CertifyError, parse_spec

    try:
        spec = parse_spec(spec_text) if spec_text else {}
    except (ValueError, CertifyError) as exc:
        raise click.BadParameter(str(exc).splitlines()[0], param_hint="--spec") from None
    body: dict[str, Any] = {"conditions": n, "spec": spec}
    if seed is not None:
        body["seed"] = seed
    client = _client(url)
    job = submit_job(client, f"/studies/{study_id}/trials/{trial}/certify", body)
    if no_wait:
        _print(job, as_json, f"queued job {job['id']}: {job['url']}")
        return
    report = follow_job(client, job, quiet=as_json)
    _print(report, as_json, certification_text(report))


def certify_on_server(
    url: str,
    gains: Any,
    *,
    label: str,
    scenario: str | None,
    mission_file: str | None,
    vehicle: str | None,
    duration: float | None,
    n: int,
    seed: int,
    spec: dict[str, float],
    cspec: dict[str, Any],
    quiet: bool,
    worst_case: int = 0,
) -> dict[str, Any]:
    """``certify --server``: submit the certification as a job (``POST /certify``), follow
    it, and return its report. The baseline is labelled ``baseline`` by the service."""
    client = _client(url)
    body: dict[str, Any] = {
        "Q": list(gains.gains.q),
        "R": list(gains.gains.r),
        "groups": gains.groups_json(),
        "label": label[:60],
        "conditions": n,
        "seed": seed,
        "spec": spec,
        "conditions_spec": cspec,
        "worst_case": worst_case,
    }
    if mission_file is not None:
        text = Path(mission_file).read_text(encoding="utf-8")
        body["mission"] = client.json("POST", "/missions", json={"yaml": text})["hash"]
    else:
        body["scenario"] = scenario
    if vehicle is not None:
        body["vehicle"] = vehicle
    if duration is not None:
        body["duration"] = duration
    return follow_job(client, submit_job(client, "/certify", body), quiet=quiet)
