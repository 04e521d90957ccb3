"""Compare the tuner's samplers: best-so-far against trials, and the best gains' figures.

For each scenario, sampler and seed this runs a real study (SQLite file storage, the
default scalar objective, median pruner) and records the best value after every trial and the
best trial's max position errors, energy and peak force against the paper's gains.

    python benchmarks/samplers.py                          # 300 trials, 3 seeds (long)
    python benchmarks/samplers.py --trials 60 --seeds 1    # a quick look
    python benchmarks/samplers.py --json                   # machine-readable summary

Writes ``docs/results/samplers/samplers.png`` (median best-so-far over seeds, one panel per
scenario) and ``docs/results/samplers/samplers.json`` (all curves and figures) unless ``--out``
says otherwise.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from multiprocessing import get_context  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

DEFAULT_SAMPLERS = ("tpe", "cmaes", "nsga2", "qmc", "random", "ga", "hill")
DEFAULT_SCENARIOS = ("spiral", "station-dist", "spiral-path")


def _figures(metrics: dict[str, Any]) -> dict[str, float]:
    e = metrics["max_error"]
    return {
        "x": e["x"],
        "y": e["y"],
        "z": e["z"],
        "psi": e["psi"],
        "energy": metrics["energy"],
        "peak_force": max(metrics["peak_tau"][:3]),
        "saturated_fraction": metrics["saturated_fraction"],
    }


def run_one(
    scenario: str,
    sampler: str,
    seed: int,
    trials: int,
    db_dir: str,
    objective: dict[str, Any] | None = None,
    pruner: str = "median",
) -> dict[str, Any]:
    """One study; returns its best-so-far curve and the best and paper figures."""
    import optuna

    from tuner import StudySpec, open_tuning, run_tuning

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    url = f"sqlite:///{Path(db_dir) / f'bench-{os.getpid()}.db'}"
    spec = StudySpec.parse(
        {
            "name": f"{scenario}-{sampler}-{seed}",
            "scenarios": [scenario],
            "sampler": sampler,
            "n_trials": trials,
            "seed": seed,
            "pruner": pruner,
            **({"objective": objective} if objective else {}),
        }
    )
    start = time.perf_counter()
    tuning = open_tuning(spec, url)
    run_tuning(tuning)
    seconds = time.perf_counter() - start
    curve, best = [], math.inf
    states = {"COMPLETE": 0, "PRUNED": 0, "FAIL": 0}
    for t in sorted(tuning.study.get_trials(deepcopy=False), key=lambda t: t.number):
        states[t.state.name] = states.get(t.state.name, 0) + 1
        if t.value is not None and t.state.name == "COMPLETE":
            best = min(best, t.value)
        curve.append(best)
    b = tuning.study.best_trial
    paper = tuning.paper_trial()
    assert paper is not None
    return {
        "scenario": scenario,
        "sampler": sampler,
        "seed": seed,
        "seconds": seconds,
        "curve": curve,
        "states": states,
        "best_value": b.value,
        "paper_value": paper.value,
        "best": _figures(b.user_attrs["metrics"][scenario]),
        "paper": _figures(paper.user_attrs["metrics"][scenario]),
        "best_Q": b.user_attrs["Q"],
        "best_R": b.user_attrs["R"],
        "best_trial": b.number,
    }


def _plot(
    runs: list[dict[str, Any]], scenarios: list[str], samplers: list[str], path: Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(scenarios), figsize=(5.2 * len(scenarios), 4.2), squeeze=False)
    for ax, sc in zip(axes[0], scenarios, strict=True):
        for name in samplers:
            curves = [r["curve"] for r in runs if r["scenario"] == sc and r["sampler"] == name]
            if not curves:
                continue
            n = min(len(c) for c in curves)
            med = np.median(np.array([c[:n] for c in curves]), axis=0)
            ax.plot(np.arange(1, n + 1), med, label=name, lw=1.4)
        paper = next(r["paper_value"] for r in runs if r["scenario"] == sc)
        ax.axhline(paper, color="k", ls="--", lw=1, label="paper's gains")
        ax.set_title(sc)
        ax.set_xlabel("trial")
        ax.set_ylabel("best objective so far (median over seeds)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    axes[0][0].legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _table(runs: list[dict[str, Any]], scenarios: list[str], samplers: list[str]) -> str:
    lines = [
        "| scenario | gains | value | max err x, y, z (m) | psi (rad) | energy | peak force (N) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for sc in scenarios:
        p = next(r for r in runs if r["scenario"] == sc)
        pp = p["paper"]
        lines.append(
            f"| {sc} | paper | {p['paper_value']:.3f} | {pp['x']:.3f}, {pp['y']:.3f}, "
            f"{pp['z']:.3f} | {pp['psi']:.3f} | {pp['energy']:.3g} | "
            f"{pp['peak_force']:.0f} |"
        )
        for name in samplers:
            rs = [r for r in runs if r["scenario"] == sc and r["sampler"] == name]
            if not rs:
                continue
            med = float(np.median([r["best_value"] for r in rs]))
            top = min(rs, key=lambda r: r["best_value"])
            b = top["best"]
            lines.append(
                f"| {sc} | {name} (median {med:.3f}; best of {len(rs)} seeds:) | "
                f"{top['best_value']:.3f} | {b['x']:.3f}, {b['y']:.3f}, {b['z']:.3f} | "
                f"{b['psi']:.3f} | {b['energy']:.3g} | {b['peak_force']:.0f} |"
            )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=300)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--samplers", default=",".join(DEFAULT_SAMPLERS))
    ap.add_argument("--scenarios", default=",".join(DEFAULT_SCENARIOS))
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument(
        "--out", default="docs/results/samplers", help="folder for samplers.png and samplers.json"
    )
    ap.add_argument("--json", action="store_true")
    ap.add_argument(
        "--objective",
        default=None,
        metavar="JSON",
        help='objective spec, e.g. \'{"peak_cap": 5, "weights": {"energy": 0}}\'',
    )
    ap.add_argument("--pruner", default="median", choices=["median", "halving", "none"])
    args = ap.parse_args()
    objective = json.loads(args.objective) if args.objective else None
    samplers = [s for s in args.samplers.split(",") if s]
    scenarios = [s for s in args.scenarios.split(",") if s]
    jobs = [(sc, sa, seed) for sc in scenarios for sa in samplers for seed in range(args.seeds)]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    runs: list[dict[str, Any]] = []
    with (
        tempfile.TemporaryDirectory() as tmp,
        ProcessPoolExecutor(max_workers=args.processes, mp_context=get_context("spawn")) as pool,
    ):
        futures = [
            pool.submit(run_one, sc, sa, seed, args.trials, tmp, objective, args.pruner)
            for sc, sa, seed in jobs
        ]
        for i, f in enumerate(futures, 1):
            r = f.result()
            runs.append(r)
            if not args.json:
                print(
                    f"[{i}/{len(jobs)}] {r['scenario']} {r['sampler']} seed {r['seed']}: "
                    f"best {r['best_value']:.4f} (paper {r['paper_value']:.4f}) "
                    f"in {r['seconds']:.0f} s",
                    file=sys.stderr,
                    flush=True,
                )
    report = {
        "trials": args.trials,
        "seeds": args.seeds,
        "samplers": samplers,
        "scenarios": scenarios,
        "objective": objective,
        "pruner": args.pruner,
        "wall_s": time.perf_counter() - start,
        "machine": {
            "cpu": platform.machine(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
        },
        "runs": runs,
    }
    (out / "samplers.json").write_text(json.dumps(report, indent=1))
    _plot(runs, scenarios, samplers, out / "samplers.png")
    if args.json:
        print(
            json.dumps(
                {k: v for k, v in report.items() if k != "runs"}
                | {"table": _table(runs, scenarios, samplers)}
            )
        )
    else:
        print(_table(runs, scenarios, samplers))
        print(f"\nwall time {report['wall_s']:.0f} s; figure {out / 'samplers.png'}")


if __name__ == "__main__":
    main()
