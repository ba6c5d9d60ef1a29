"""Public files the tests read, unchanged and never committed (tests/data/README.md).

Each is looked for in the project's ``shared/data/<topic>/`` beside the repository and in
an untracked ``tests/data/<topic>/``; its sha256 is checked, and a test that needs a file
that is in neither place skips, naming the file and where it looked.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA_DIRS = (ROOT.parent / "shared" / "data", ROOT / "tests" / "data")


def public_file(relative: str, sha256: str, what: str = "public file") -> Path:
    """The path of ``<topic>/<name>`` with the sha256 tests/data/README.md gives, or a skip."""
    for folder in DATA_DIRS:
        path = folder / relative
        if path.is_file():
            digest = hashlib.sha256(path.read_bytes()).hexdigest()
            if digest != sha256:
                pytest.fail(f"{path}: sha256 {digest}, tests/data/README.md says {sha256}")
            return path
    where = " or ".join(str(d / Path(relative).parent) for d in DATA_DIRS)
    pytest.skip(f"{what} {relative} (see tests/data/README.md) is in neither {where}")
