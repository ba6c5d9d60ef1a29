"""kerchief — experiment data pipeline for dynamic cloth manipulation.

Importing the package is cheap and never needs an optional extra: torch, sam2,
pyrealsense2 and ray are imported only where they are used, and a missing one is
reported by the constructor that needs it with the exact ``pip install`` hint.

Numba's parallel kernels run on its ``omp`` threading layer here, whose idle workers spin by
default and count as CPU time: the package asks for passive waiting (sleeping workers) unless
``OMP_WAIT_POLICY`` is already set (docs/performance.md, "Threading": the batch's CPU time
per rollout 5.5-5.8 -> 4.1-4.2 ms). It takes effect when the first parallel kernel starts.
"""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from kerchief.errors import (  # noqa: E402  (the wait policy before anything loads OpenMP)
    ConfigError,
    DataError,
    KerchiefError,
    MissingDependencyError,
)

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "DataError",
    "KerchiefError",
    "MissingDependencyError",
    "__version__",
]
