"""The estimate stage of the closed loop: what the controller is given of the vehicle's state,
from what the sensors reported.

A stage is one plain Python function with the contract

    step(k, dt, y, cmd, state, params, out) -> None

called once per control step k (period ``dt``) with the sensors' report ``y`` (12,), the
commands computed so far ``cmd`` (rows 0 .. k - 1 of the (n + 1, 6) array), the stage's own
memory ``state`` (kept between steps, zeros at the start) and its settings ``params``; it
writes the estimate (12,) into ``out``. The reference engine calls the function as it is; the
fast engine compiles the same function once (numba ``cfunc``, cached on disk) and its loops
call it through a function pointer, so a new stage runs in both engines without a change to
either. Use only what numba compiles in ``nopython`` mode: loops, ``math``, indexing.

After python-control's estimator I/O systems (``create_estimator_iosystem``, handed to the
closed loop as an argument) and the navigation filters of Fossen's MSS.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
StepFn = Callable[[int, float, Array, Array, Array, Array, Array], None]


def identity(
    k: int, dt: float, y: Array, cmd: Array, state: Array, params: Array, out: Array
) -> None:
    """The controller is given what the sensors report (the loop of the paper and of every
    earlier figure)."""
    for i in range(12):
        out[i] = y[i]


@dataclass(frozen=True)
class Estimator:
    """An estimate stage: its function, the size of its memory and its settings."""

    step: StepFn
    n_state: int = 0
    params: tuple[float, ...] = ()
    name: str = "none"

    def initial_state(self, lanes: int | None = None) -> Array:
        """Zeros: (n_state,), or (lanes, n_state) for the lockstep loop (never empty, so
        that the compiled loops see one array type)."""
        n = max(self.n_state, 1)
        return np.zeros(n if lanes is None else (lanes, n))

    def params_array(self) -> Array:
        """``params`` as an array (never empty)."""
        return np.array(self.params if self.params else (0.0,), dtype=np.float64)

    def compiled(self) -> Any:
        """The compiled stage, for the fast engine's loops."""
        return _compile(self.step)


#: The stage of a loop with no navigation filter.
IDENTITY = Estimator(identity)


@functools.cache
def _signature() -> Any:
    from numba import types

    f1, f2 = types.float64[::1], types.float64[:, ::1]
    return types.void(types.int64, types.float64, f1, f2, f1, f1, f1)


@functools.cache
def _compile(step: StepFn) -> Any:
    # Compiled on first use (not at import); numba caches a module-level function's
    # compiled code on disk, so a process pays this once per function and machine. A
    # function with no file to cache beside (typed at a prompt) is compiled per process.
    from numba import cfunc

    try:
        return cfunc(_signature(), cache=True)(step)
    except RuntimeError:
        return cfunc(_signature())(step)


__all__ = ["IDENTITY", "Estimator", "identity"]
