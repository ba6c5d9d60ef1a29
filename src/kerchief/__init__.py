"""kerchief — experiment data pipeline for dynamic cloth manipulation.

Importing the package is cheap and never needs an optional extra: torch, sam2,
pyrealsense2 and ray are imported only where they are used, and a missing one is
reported by the constructor that needs it with the exact ``pip install`` hint.
"""

from kerchief.errors import (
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
