"""Identification end to end: gains tuned robustly on the identified vehicle against gains
tuned on the bundled one, both flown on the hidden vehicle (issue #41's end-to-end table).

    python benchmarks/identify_e2e.py                          # 5 vehicles, 100 trials, 200
    python benchmarks/identify_e2e.py --vehicles 1 --trials 12 --held-out 16 --json  # a look

The mission is the bundled BlueROV2 survey (``examples/bluerov2-survey.yaml``) flown in the
navigation loop: the typical sensors, the EKF, the lead, the model's feedforward at 1. For
each hidden vehicle (the bundled BlueROV2 Heavy with every water parameter scaled by a factor
in [1/2, 2] drawn from its seed, ``tests/sim_core/test_identify.hidden_vehicle``):

1. the bundled vehicle's excitation plan (5 minutes) is flown on it and logged, and the log
   identified from the bundled file (``identify --plan``, ``simulate --save-log``,
   ``identify``);
2. a robust study tunes on the identified file, its plants drawn from the file's covariance
   (``tune --plants identified[:SCALE]``);
3. every gain set is flown on the hidden vehicle (the plant) with its own file as the
   controller's model, on the same held-out conditions: sensor noise seeds and a water
   current, drawn from a seed no study used.

One robust study on the bundled file (its default percentage ranges) gives the gains every
hidden vehicle is compared against; the two Bryson baselines (bundled file, identified file)
are flown too, so that the table separates what the model gives from what the tuning gives.
Printed per vehicle: p99 (and median) over the held-out conditions of the largest
position-axis error over the survey's second half, for the four sets, and the paired
difference identified-tuned minus bundled-tuned (its median and the share of conditions
where the identified set is better). Every study runs through the CLI (``sdre-tune tune``)
in its own process, as a user runs it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: The vehicle the survey is flown on: the box, as identification models the thrusters.
BOX = "bluerov2-heavy-box"
#: The held-out draw's seed: no study below draws from it.
HELD_OUT_SEED = 90_001


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=5, help="hidden vehicles")
    ap.add_argument("--first-seed", type=int, default=101, help="the first hidden seed")
    ap.add_argument("--trials", type=int, default=100, help="each study's trials")
    ap.add_argument("--k", type=int, default=8, help="each robust study's conditions")
    ap.add_argument("--held-out", type=int, default=200, help="held-out conditions")
    ap.add_argument("--scale", type=float, default=1.0, help="the covariance's scale")
    ap.add_argument("--current", type=float, default=0.05, help="held-out current, m/s")
    ap.add_argument(
        "--tune-current", type=float, default=0.0, help="the studies' current range, m/s"
    )
    ap.add_argument("--sampler", default="tpe")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    if a.vehicles < 1 or a.trials < 2 or a.k < 1 or a.held_out < 1:
        ap.error("--vehicles, --k and --held-out must be at least 1, --trials at least 2")
    if not 0.0 < a.scale <= 10.0:
        ap.error("--scale must be in (0, 10]")
    if not (0.0 <= a.current <= 5.0 and 0.0 <= a.tune_current <= 5.0):
        ap.error("--current and --tune-current must be between 0 and 5 m/s")
    return a


def mission(folder: Path) -> Path:
    """The survey in the navigation loop, with the model's feedforward."""
    doc = yaml.safe_load((ROOT / "examples" / "bluerov2-survey.yaml").read_text("utf-8"))
    doc["name"] = "bluerov2-survey-nav"
    # Flown on the box, as identification models the thrusters (docs/reference/logs.md): the
    # start is bluerov2-heavy-box, and the survey's own allocation needs thrusters.
    doc["vehicle"] = BOX
    doc["loop"] = {
        **{k: v for k, v in doc.get("loop", {}).items() if k != "allocation"},
        "thruster_lag": 0.1,
        "sensors": "typical",
        "estimator": "ekf",
        "command": "lead",
        "feedforward": 1.0,
    }
    path = folder / "survey-nav.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return path


def identified(seed: int, folder: Path) -> tuple[Path, Path, dict[str, Any]]:
    """(hidden file, identified file, the fit's figures) of hidden vehicle ``seed``."""
    from sim_core.identification import identify_vehicle
    from sim_core.idlog import log_of_run, log_text, parse_log
    from sim_core.idplan import excitation_plan
    from sim_core.mission import scenario_from_mission
    from sim_core.simulate import simulate
    from sim_core.vehicle import load_params, vehicle_toml
    from tests.sim_core.test_identify import hidden_vehicle

    start = load_params(BOX)
    hidden = dataclasses.replace(hidden_vehicle(seed), name=f"hidden-{seed}")
    hidden_path = folder / f"hidden-{seed}.toml"
    hidden_path.write_text(vehicle_toml(hidden), encoding="utf-8")
    plan = excitation_plan(start, BOX)
    run = simulate(
        scenario_from_mission(plan).with_overrides(plant=str(hidden_path), noise_seed=seed)
    )
    log = parse_log(log_text(log_of_run(run)))
    t0 = time.perf_counter()
    found = identify_vehicle(log, start, name=f"identified-{seed}")
    took = time.perf_counter() - t0
    fit_path = folder / f"identified-{seed}.toml"
    fit_path.write_text(vehicle_toml(found.vehicle), encoding="utf-8")
    return hidden_path, fit_path, {"identify_seconds": round(took, 1)}


def tune(
    a: argparse.Namespace, survey: Path, vehicle: str, plants: str, study: str, folder: Path
) -> tuple[Path, float]:
    """A robust study through the CLI; (its export, its seconds)."""
    export = folder / f"{study}.yaml"
    cmd = [
        sys.executable, "-m", "sdre_tune", "tune", "--mission", str(survey),
        "--vehicle", vehicle, "--sampler", a.sampler, "--trials", str(a.trials),
        "--conditions", str(a.k), "--plants", plants, "--group", "filter", "--seed", "1",
        "--jobs", "2", "--storage", f"sqlite:///{folder / 'studies.db'}", "--study", study,
        "--export", str(export), "--no-progress",
    ]  # fmt: skip
    if a.tune_current > 0:
        c = f"{a.tune_current:g}"
        cmd += ["--current-range", f"{c},{c},0"]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=folder, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"tune {study} failed: {done.stderr.strip() or done.stdout.strip()}")
    return export, time.perf_counter() - t0


def flown(
    survey: Path, model: str, hidden: Path, gains: Any, conds: list[Any], pool: Any
) -> np.ndarray:
    """The position error (m, NaN where the run diverged) of ``gains`` on every held-out
    condition: the controller's model is ``model``, the plant the hidden vehicle."""
    from sim_core.mission import load_mission
    from sim_core.vehicle import load_params
    from tuner.certify import run_part, split

    vehicle: Any = model if not model.endswith(".toml") else load_params(model)
    sc = load_mission(str(survey), vehicle=vehicle).with_overrides(plant=str(hidden))
    chunks = [conds[i:j] for i, j in split(len(conds), 2)]
    parts = pool.map(run_part, [sc] * len(chunks), [gains] * len(chunks), chunks)
    runs = [r for part in parts for r in part]
    return np.array([np.nan if r["diverged"] else r["position"] for r in runs])


def _p(x: np.ndarray, q: float) -> float:
    """Percentile ``q`` of ``x``, a diverged run (NaN) counted as infinitely bad."""
    return float(np.percentile(np.where(np.isnan(x), np.inf, x), q))


def baselines(survey: Path, model: str, groups: Any) -> Any:
    """The Bryson baseline of ``model`` on the survey, with ``groups`` (the study's)."""
    from sim_core.mission import load_mission
    from sim_core.vehicle import load_params
    from tuner.candidate import with_defaults

    vehicle: Any = model if not model.endswith(".toml") else load_params(model)
    return with_defaults(load_mission(str(survey), vehicle=vehicle).paper_gains, groups)


def main(argv: list[str] | None = None) -> int:
    from tuner.candidate import load_candidate
    from tuner.conditions import ConditionsSpec, draw

    a = _args(argv)
    t_all = time.perf_counter()
    rows: list[dict[str, Any]] = []
    with (
        tempfile.TemporaryDirectory() as d,
        ProcessPoolExecutor(2, mp_context=get_context("spawn")) as pool,
    ):
        folder = Path(d)
        survey = mission(folder)
        held = ConditionsSpec(k=a.held_out, ranges={}, current=[a.current, a.current, 0.0])
        conds = draw(held, HELD_OUT_SEED, a.held_out)
        bundled_export, bundled_s = tune(a, survey, BOX, "ranges", "bundled", folder)
        bundled = load_candidate(str(bundled_export))
        bundled_base = baselines(survey, BOX, bundled.groups)
        for seed in range(a.first_seed, a.first_seed + a.vehicles):
            hidden, fit, row = identified(seed, folder)
            plants = "identified" if a.scale == 1.0 else f"identified:{a.scale:g}"
            export, tune_s = tune(a, survey, str(fit), plants, f"identified-{seed}", folder)
            tuned = load_candidate(str(export))
            sets = {
                "bundled_bryson": (BOX, bundled_base),
                "bundled_tuned": (BOX, bundled),
                "identified_bryson": (str(fit), baselines(survey, str(fit), tuned.groups)),
                "identified_tuned": (str(fit), tuned),
            }
            err = {k: flown(survey, m, hidden, g, conds, pool) for k, (m, g) in sets.items()}
            diff = err["identified_tuned"] - err["bundled_tuned"]
            row.update(
                seed=seed,
                tune_seconds=round(tune_s, 1),
                p99={k: round(_p(v, 99), 4) for k, v in err.items()},
                median={k: round(_p(v, 50), 4) for k, v in err.items()},
                diverged={k: int(np.isnan(v).sum()) for k, v in err.items()},
                paired_median=round(float(np.nanmedian(diff)), 4),
                paired_p99_difference=round(
                    _p(err["identified_tuned"], 99) - _p(err["bundled_tuned"], 99), 4
                ),
                identified_better_share=round(float(np.mean(diff < 0)), 3),
            )
            rows.append(row)
            if not a.json:
                p = row["p99"]
                print(
                    f"hidden {seed}: p99 position bundled Bryson {p['bundled_bryson']:.4f}, "
                    f"bundled tuned {p['bundled_tuned']:.4f}, identified Bryson "
                    f"{p['identified_bryson']:.4f}, identified tuned "
                    f"{p['identified_tuned']:.4f} m; paired median "
                    f"{row['paired_median']:+.4f} m, identified better on "
                    f"{100 * row['identified_better_share']:.0f} %",
                    flush=True,
                )
    out = {
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
        "settings": {
            k: getattr(a, k)
            for k in (
                "vehicles",
                "first_seed",
                "trials",
                "k",
                "held_out",
                "scale",
                "current",
                "tune_current",
            )
        }
        | {"sampler": a.sampler, "held_out_seed": HELD_OUT_SEED},
        "bundled_tune_seconds": round(bundled_s, 1),
        "seconds": round(time.perf_counter() - t_all, 1),
        "vehicles": rows,
    }
    print(json.dumps(out) if a.json else f"done in {out['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
