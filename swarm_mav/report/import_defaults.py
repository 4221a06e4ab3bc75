"""Observer settings for imported flights (no mission), in a module of their own so that the CLI
can show them in `report --help` without importing the report (matplotlib, scipy.spatial).

A manned-pilot copter manoeuvres harder than a formation; LOCAL_POSITION_NED is an EKF output, so
its noise is small.
"""

from __future__ import annotations

__all__ = ["DEFAULT_ACCEL_NOISE_STD_MPS2", "DEFAULT_POSITION_NOISE_STD_M"]

DEFAULT_ACCEL_NOISE_STD_MPS2 = 2.0
DEFAULT_POSITION_NOISE_STD_M = 0.1
