"""Simulation engines: ``reference`` (SciPy at every step) and ``fast`` (compiled, warm start).

The fast engine's compiled kernels are imported on first use, so that code which only
needs the reference engine does not pay numba's start-up.
"""

ENGINES = ("fast", "reference")
