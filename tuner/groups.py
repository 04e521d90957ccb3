"""The parameter groups of the realistic loop's navigation and command, tuned with the gains:
``filter`` (the EKF's process and measurement noise, ``sim_core.navigation``) and ``command``
(the lead against the thrusters' lag, and the share of the model's feedforward). Registered
when ``tuner.candidate`` first looks a group up; a study names them in ``groups``
(``tune --group filter --group command``).

The entries' limits are their loop settings' bounds (``sim_core.loop_settings``); a study's
space may search anywhere within them (checked when the study is made). The ranges searched
by default, log-uniform: the process noise three decades either side of the default (a slow or
a nimble vehicle), the measurement variances a decade either side of the sensors' own
sigmas squared, the lead from a twentieth to five times the 0.1 s lag of the ``-nav``
scenarios (a longer lead only amplifies the noise left); the feedforward's share uniform
over 0 (the paper's law, its default) .. 1.

The command group declares a known good point (``Group.recommend``), which every study that
tunes it tries after its baseline: the model's feedforward at 1 and the lead at the
thrusters' lag. Why: measured (``docs/results/navigation.md``), the paper's gains with the
feedforward at 1, untuned, reach 0.24 times the paper's p99 position error on the spiral,
and the tuned sets all end near a feedforward of 1; a lead equal to a first-order lag undoes
it to first order (the lead's own design, ``sim_core.realism.led``). The filter declares
none: its defaults are already its known point.
"""

from __future__ import annotations

from collections.abc import Mapping

from sim_core import Scenario
from sim_core.loop_settings import LOOP
from tuner.candidate import Entry, Group, register


def _entry(
    name: str, setting: str, low: float, high: float, default: float, log: bool = True
) -> Entry:
    """The entry that sets the loop setting ``setting``: its unit, meaning and limits are the
    setting's (``sim_core.loop_settings``); ``low`` .. ``high`` is the range searched by
    default, within them."""
    s = LOOP[setting]
    return Entry(name, s.unit, s.help, low, high, default, log=log, setting=setting)


def _filter(sc: Scenario, v: Mapping[str, float]) -> Scenario:
    return sc.with_overrides(
        estimator="ekf",
        filter_q_lin=v["q_lin"],
        filter_q_ang=v["q_ang"],
        filter_r_scale=v["r_scale"],
    )


def _command(sc: Scenario, v: Mapping[str, float]) -> Scenario:
    return sc.with_overrides(
        command="lead", lead_time=v["lead_time"], feedforward=v.get("feedforward", 0.0)
    )


def _lag(sc: Scenario) -> float:
    """The largest first-order lag between command and thrust: the thrusters' (their
    largest time constant) when the loop flies them, else the box's per-axis lag."""
    units = sc.thrusters()
    if units is not None:
        return max((t.time_constant for t in units.units), default=0.0)
    return max(sc.thruster_lag, default=0.0)


def _command_known_good(sc: Scenario) -> dict[str, float]:
    # A loop without lag gets the entry's smallest lead (the space clips it into its bounds).
    return {"feedforward": 1.0, "lead_time": _lag(sc)}


FILTER = register(
    Group(
        "filter",
        "The navigation filter's noise settings (the EKF, sim_core.navigation)",
        (
            _entry("q_lin", "filter_q_lin", 1e-5, 10.0, 0.01),
            _entry("q_ang", "filter_q_ang", 1e-5, 10.0, 0.01),
            _entry("r_scale", "filter_r_scale", 0.1, 10.0, 1.0),
        ),
        apply=_filter,
    )
)

COMMAND = register(
    Group(
        "command",
        "The command: its lead against the thrusters' lag, and the model's feedforward",
        (
            _entry("lead_time", "lead_time", 0.005, 0.5, 0.1),
            _entry("feedforward", "feedforward", 0.0, 1.0, 0.0, log=False),
        ),
        apply=_command,
        recommend=_command_known_good,
        why="the model's feedforward at 1 and the lead at the thrusters' lag: the law's "
        "known good corner (untuned, 0.24 times the paper's p99 position error on the spiral)",
    )
)
