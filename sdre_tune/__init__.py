"""sdre-tune: the command line and the pieces that sit above every layer (plots, reports)."""

import os
from importlib.metadata import PackageNotFoundError, version

# One BLAS thread per process, unless the user chose otherwise. Why: sdre-tune's matrices are
# 12x12, where BLAS threads never help, and its parallelism is across processes (workers,
# ``tune --jobs``); OpenBLAS threads spinning beside other processes on shared cores cost
# the service 2.7x its throughput (2 workers on 2 cores: 20 against 55 trials/s, measured
# with benchmarks/study_scale.py). Set here, before anything below imports NumPy.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

try:
    __version__ = version("sdre-tune")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0+unknown"
