"""A toy loop-setting plug-in, installed into a folder by the tests that need one: a module
with a row of the loop settings' table and its stage, and the ``.dist-info`` folder pip would
write for a package that declares it (an entry point of ``sdre_tune.loop_settings``). No
project file names it: a process started with the folder on ``PYTHONPATH`` finds it."""

from __future__ import annotations

import os
from pathlib import Path

#: The toy: a second thruster lag, hidden from the controller (its model and its filter),
#: a stage with memory (the lag's state) and one number with bounds.
TOY = '''
"""A hidden second lag of the thrusters (a toy plug-in of sdre-tune's tests)."""

from sim_core.loop_settings import ForceStage, LoopSetting


def hidden_lag(k, dt, params, tau, state, out):
    a = dt / (params[0] + dt)
    for i in range(6):
        state[i] = state[i] + a * (tau[i] - state[i])
        out[i] = state[i]


SETTING = LoopSetting(
    "toy_lag",
    "s",
    "number",
    0.0,
    "A second thruster lag the controller does not know of",
    0.0,
    2.0,
    metavar="T",
    stage=ForceStage(hidden_lag, n_state=6),
)
'''

#: A plug-in whose module does not import (its error must not stop the CLI or the service).
BROKEN = "raise RuntimeError('the toy is broken')\n"


def install_toy(
    root: Path, *, source: str = TOY, name: str = "sdre_toy_lag", setting: str = "toy_lag"
) -> dict[str, str]:
    """Install the toy plug-in under ``root`` (its setting named ``setting``: two toys may be
    installed side by side); the environment a process needs to find it."""
    root.mkdir(parents=True, exist_ok=True)
    (root / f"{name}.py").write_text(source.replace('"toy_lag"', repr(setting)))
    info = root / f"{name}-0.1.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        f"[sdre_tune.loop_settings]\n{setting} = {name}:SETTING\n"
    )
    path = os.pathsep.join(p for p in (str(root), os.environ.get("PYTHONPATH")) if p)
    return {"PYTHONPATH": path}
