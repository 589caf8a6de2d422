"""vehicle_sim: a PX4-like MAVLink SITL stub flying the paper's UAV model (3)."""

import gcs_bearing as _gcs_bearing  # noqa: F401  (one BLAS thread: see gcs_bearing/__init__.py)
