"""The parameter groups of the realistic loop's navigation and command, tuned with the gains:
``filter`` (the EKF's process and measurement noise, ``sim_core.navigation``) and ``command``
(the lead against the thrusters' lag, and the share of the model's feedforward). Registered
when ``tuner.candidate`` first looks a group up; a study names them in ``groups``
(``tune --group filter --group command``).

Bounds, log-uniform: the process noise three decades either side of the default (a slow or
a nimble vehicle), the measurement variances a decade either side of the sensors' own
sigmas squared, the lead from a twentieth to five times the 0.1 s lag of the ``-nav``
scenarios (a longer lead only amplifies the noise left); the feedforward's share uniform
over 0 (the paper's law, its default) .. 1.
"""

from __future__ import annotations

from collections.abc import Mapping

from sim_core import Scenario
from sim_core.loop_settings import LOOP
from tuner.candidate import Entry, Group, register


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


FILTER = register(
    Group(
        "filter",
        "The navigation filter's noise settings (the EKF, sim_core.navigation)",
        (
            Entry("q_lin", LOOP["filter_q_lin"].unit, LOOP["filter_q_lin"].help, 1e-5, 10.0, 0.01),
            Entry("q_ang", LOOP["filter_q_ang"].unit, LOOP["filter_q_ang"].help, 1e-5, 10.0, 0.01),
            Entry("r_scale", "x", LOOP["filter_r_scale"].help, 0.1, 10.0, 1.0),
        ),
        apply=_filter,
    )
)

COMMAND = register(
    Group(
        "command",
        "The command: its lead against the thrusters' lag, and the model's feedforward",
        (
            Entry("lead_time", "s", LOOP["lead_time"].help, 0.005, 0.5, 0.1),
            Entry("feedforward", "x", LOOP["feedforward"].help, 0.0, 1.0, 0.0, log=False),
        ),
        apply=_command,
    )
)
