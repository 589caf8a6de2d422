"""gcs-bearing: bearing-only formation coordination of PX4/MAVLink drone teams."""

import os as _os

# Our matrices are small and our loops latency-bound: BLAS worker threads only
# spin against the control loop (a 600x600 Cholesky took 0.8 s instead of 6 ms
# on a loaded 2-core machine). One thread unless the user says otherwise; this
# only takes effect if numpy has not been imported yet.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
