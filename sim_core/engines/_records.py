"""The records the compiled loops take: named tuples, whose fields numba reads as a struct's,
so that a loop takes a few of them instead of dozens of arrays and flags (``_stages``).

In the lanes loop the per-condition fields carry a leading lane axis
(``VehicleRec.prm_plant`` (L, N_PRM), ``cur`` (L, 3), ``has_cur`` (L,) uint8;
``TrajectoryRec.x`` (L, n + 1, 12), ``tau`` and ``tau_cmd`` (L, n + 1, 6), ``meas``
(L, n + 1, 12) or (L, 1, 12) without noise).
"""

from __future__ import annotations

from collections import namedtuple

#: The controller's model ``prm`` and the plant's (``prm_plant``: a mismatched vehicle), the
#: water current ``cur`` and whether there is one (``has_cur``).
VehicleRec = namedtuple("VehicleRec", ["prm", "prm_plant", "cur", "has_cur"])
#: The control law: Q and R diagonals, whether the disturbance is known to it, the
#: feedforward's share and its force along the reference ((n + 1, 6); (1, 6) zeros at share 0).
LawRec = namedtuple("LawRec", ["qd", "rd", "dist_known", "ff_share", "ff"])
#: The warm-started Riccati solve's settings.
SolverRec = namedtuple("SolverRec", ["tol", "max_iter", "extrapolate", "chord"])
#: The loop: horizon, step, divergence bound, sensing (errors at all; a multi-rate suite and
#: each entry's latency in steps), the actuators (delay in steps, saturation, the lag's
#: coefficients, the rate limit as the change allowed in one step), the command's lead
#: (T / dt per axis) and the steps the law looks ahead in the reference
#: (``Scenario.ahead_steps``), the steps from one Riccati solve to the next (``hold``,
#: ``Scenario.solve_steps``), a plug-in's stage (``extra``, a ``PluginRec``).
LoopRec = namedtuple(
    "LoopRec",
    [
        "n_steps",
        "dt",
        "bound",
        "noisy",
        "suite",
        "lat",
        "delay",
        "saturation",
        "actuators",
        "lag_a",
        "rate_on",
        "rate_step",
        "lead_on",
        "lead",
        "ahead",
        "hold",
        "extra",
        "thr",
    ],
)
#: A plug-in setting's stage (``sim_core.loop_settings.ForceStage``; ``LoopRec.extra``):
#: whether the run has one, its compiled function, its params, memory and output (a lane axis
#: first in the lanes loop). Off, the plant receives the actuators' output as it is.
PluginRec = namedtuple("PluginRec", ["on", "fn", "params", "state", "out"])
#: The run's arrays: state, reference, Delta_f on the half-step grid, applied and commanded
#: forces, sensor errors, the estimates the controller was given, and with thrusters each
#: thruster's thrust and the allocation's demand of it ((n + 1, n_thr); (1, 1) without).
TrajectoryRec = namedtuple(
    "TrajectoryRec", ["x", "z", "df", "tau", "tau_cmd", "meas", "x_est", "thrust", "thrust_cmd"]
)
#: The estimate stage (``sim_core.estimators``): its compiled function, its memory and
#: settings, and the last step it has estimated (-1 before the first), so that a step the
#: loop re-enters after a hand-back or a pause is estimated once.
EstimatorRec = namedtuple("EstimatorRec", ["fn", "state", "params", "done"])
#: The scalar kernels' scratch arrays (``_kernels.Workspace.arrays()``).
WorkRec = namedtuple(
    "WorkRec", ["mats", "cols", "vecs", "m6", "m3", "work", "ints", "chars", "piv"]
)
#: The lanes loop's per-lane state: each lane's exit code (``_lanes.RUNNING`` while it
#: flies) and the step it names, the lanes solved at k0 (``skip``) and those to hand back
#: (``need``), the shared chord's state, the group's counters, each lane's hard steps and
#: their limit (negative: none).
LaneRec = namedtuple(
    "LaneRec", ["done", "end", "skip", "need", "cstate", "shared", "hard", "limit"]
)
#: The lanes kernels' scratch arrays (``_lanes.LaneWorkspace``): matrices, the lanes' A_eta,
#: B_v and G, vectors, the Sylvester buffer, flags, and the group's width as a tuple of that
#: many zeros (``_lanes.width_token``: the width is part of the type, a constant to the
#: kernels).
LaneWorkRec = namedtuple("LaneWorkRec", ["m", "g6", "v", "s", "flags", "width"])
