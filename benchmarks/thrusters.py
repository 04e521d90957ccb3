"""The BlueROV2 survey on the box and on its thrusters, baseline and tuned (issue #42's table).

    python benchmarks/thrusters.py                          # 60-trial studies, seeds 1..3
    python benchmarks/thrusters.py --trials 8 --seeds 1 --json   # a look

Three ways of flying the same hull (``examples/bluerov2-survey.yaml`` and its box variant):

- ``box``: ``examples/bluerov2-survey-box.yaml``, the Heavy as a box on the wrench that its
  thrusters can always deliver (``bluerov2-heavy-box``: 37.9 N surge), each axis lagged 0.1 s;
- ``scale``: the survey as bundled, its eight thrusters mixed as ArduSub mixes them (the
  pseudo-inverse, scaled down together when a thruster would pass its limit);
- ``lsq``: the same thrusters, the bounded least-squares allocation.

For each, a study tunes the gains (``sdre-tune tune``, TPE, every seed in ``--seeds``, one
process, so that a seed gives the same study exactly), and every set (each way's Bryson
baseline and each study's export) is flown on every way. Printed per set and way: the
largest position-axis error and the yaw error over the survey's second half, the share of
steps with the command past some axis's limit (the box's, or the thrusters' capacity), the
share with some thruster at its limit, and the command's variation (N/s, the largest of X,
Y, Z). Each study runs through the CLI in its own process, as a user runs it.
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: The three ways: the mission file and the allocation each flies.
WAYS = {
    "box": ("examples/bluerov2-survey-box.yaml", "box"),
    "scale": ("examples/bluerov2-survey.yaml", "scale"),
    "lsq": ("examples/bluerov2-survey.yaml", "lsq"),
}


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=60, help="each study's trials")
    ap.add_argument("--seeds", type=int, default=3, help="studies per way (seeds 1..N)")
    ap.add_argument("--sampler", default="tpe")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    if a.trials < 2 or not 1 <= a.seeds <= 20:
        ap.error("--trials must be at least 2 and --seeds between 1 and 20")
    return a


def scenario(way: str) -> Any:
    """The survey as ``way`` flies it."""
    from sim_core.mission import load_mission

    path, allocation = WAYS[way]
    sc = load_mission(str(ROOT / path))
    return sc if sc.allocation == allocation else sc.with_overrides(allocation=allocation)


def tune(
    a: argparse.Namespace, way: str, seed: int, folder: Path
) -> tuple[Path, float, dict[str, int]]:
    """One study of ``way`` through the CLI; (its export, its seconds, its trials' counts:
    complete, pruned, failed, as the CLI's summary says them)."""
    path, allocation = WAYS[way]
    export = folder / f"{way}-{seed}.yaml"
    cmd = [
        sys.executable, "-m", "sdre_tune", "tune", "--mission", str(ROOT / path),
        "--allocation", allocation, "--sampler", a.sampler, "--trials", str(a.trials),
        "--seed", str(seed), "--jobs", "1", "--storage", f"sqlite:///{folder / 'studies.db'}",
        "--study", f"{way}-{seed}", "--export", str(export), "--no-progress",
    ]  # fmt: skip
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=folder, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"tune {way} {seed} failed: {done.stderr.strip() or done.stdout.strip()}")
    took = time.perf_counter() - t0
    found = re.search(r"(\d+) complete, (\d+) pruned, (\d+) failed", done.stdout)
    if found is None:
        raise SystemExit(f"tune {way} {seed}: no trial counts in its output")
    counts = dict(zip(("complete", "pruned", "failed"), map(int, found.groups()), strict=True))
    return export, took, counts


def figures(way: str, gains: Any) -> dict[str, Any]:
    """``gains`` (a Candidate) flown on ``way``: the table's figures of that run."""
    from sim_core.simulate import simulate

    sc = gains.adjust(scenario(way))
    run = simulate(sc, gains.gains)
    m = run.metrics
    thr = m.thrusters
    return {
        "position": round(max(m.max_error[a] for a in ("x", "y", "z")), 4),
        "yaw": round(m.max_error["psi"], 4),
        "axes_saturated": round(m.saturated_fraction if thr is None else max(m.saturated_axes), 3),
        "thrusters_saturated": None if thr is None else round(thr["saturated_fraction"], 3),
        "variation": round(max(m.tau_variation[:3]), 1),
        "diverged": run.diverged,
    }


def _median(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The median of each figure over the seeds' rows (None stays None)."""
    out: dict[str, Any] = {}
    for k in rows[0]:
        vals = [r[k] for r in rows]
        if k == "diverged":
            out[k] = sum(bool(v) for v in vals)
        elif vals[0] is None:
            out[k] = None
        else:
            out[k] = round(statistics.median(vals), 4)
    return out


def _line(name: str, way: str, f: dict[str, Any]) -> str:
    thr = "-" if f["thrusters_saturated"] is None else f"{100 * f['thrusters_saturated']:.1f} %"
    return (
        f"{name:<16} on {way:<5}: position {f['position']:.4f} m, yaw {f['yaw']:.4f} rad, "
        f"axes saturated {100 * f['axes_saturated']:.1f} %, thrusters at a limit {thr}, "
        f"variation {f['variation']:.0f} N/s"
        + (f", diverged {f['diverged']}" if f["diverged"] else "")
    )


def main(argv: list[str] | None = None) -> int:
    from tuner.candidate import load_candidate, with_defaults

    a = _args(argv)
    t_all = time.perf_counter()
    seeds = list(range(1, a.seeds + 1))
    table: dict[str, dict[str, Any]] = {}
    seconds: dict[str, list[float]] = {}
    per_seed: dict[str, dict[str, list[dict[str, Any]]]] = {}
    trials: dict[str, list[dict[str, int]]] = {}
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        for way in WAYS:
            base = with_defaults(scenario(way).paper_gains)
            table[f"{way} baseline"] = {w: figures(w, base) for w in WAYS}
            runs: dict[str, list[dict[str, Any]]] = {w: [] for w in WAYS}
            seconds[way], trials[way] = [], []
            for seed in seeds:
                export, took, counts = tune(a, way, seed, folder)
                seconds[way].append(round(took, 1))
                trials[way].append(counts)
                tuned = load_candidate(str(export))
                for w in WAYS:
                    runs[w].append(figures(w, tuned))
            table[f"{way} tuned"] = {w: _median(r) for w, r in runs.items()}
            per_seed[f"{way} tuned"] = runs
            if not a.json:
                print(f"{way} studies' trials (complete, pruned, failed): "
                      + "; ".join(f"{c['complete']}, {c['pruned']}, {c['failed']}"
                                  for c in trials[way]), flush=True)  # fmt: skip
                for name in (f"{way} baseline", f"{way} tuned"):
                    for w, f in table[name].items():
                        print(_line(name, w, f), flush=True)
    out = {
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
        "settings": {"trials": a.trials, "seeds": seeds, "sampler": a.sampler},
        "tune_seconds": seconds,
        "trials": trials,
        "seconds": round(time.perf_counter() - t_all, 1),
        "table": table,
        "per_seed": per_seed,
    }
    done = f"done in {out['seconds']:.0f} s (tuned: the median of seeds {seeds})"
    print(json.dumps(out) if a.json else done)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
