"""Turn results into strict JSON values: NaN/inf -> null, numpy scalars/arrays -> Python."""

from __future__ import annotations

import math
from pathlib import PurePath
from typing import Any


def to_jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, PurePath):
        return str(value)
    if hasattr(value, "item") and callable(value.item) and getattr(value, "ndim", 0) == 0:
        return to_jsonable(value.item())  # numpy scalar
    if hasattr(value, "tolist"):
        return to_jsonable(value.tolist())
    return value
