"""The measuring stage loads its compiled kernels while it starts, not on a later frame: the
tracker's per-frame pass and the simulator's kernels (numba's cache, ~0.2 s together) on
the first frame, so no later frame of a live run waits for them. Loading them early changes
no value."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np

from kerchief.segmentation.classical import ClassicalTracker
from kerchief.stage.options import ProcessOptions
from kerchief.stage.prepare import iter_frame_records, prepare_session
from kerchief.stage.simulate import IncrementalSimulator

# A fresh interpreter (nothing loaded yet) runs the live stage (no read-ahead) and names,
# per frame, the compiled functions that gained machine code while it was measured.
LOADS_PER_FRAME = """
import json, sys
from numba.core.registry import CPUDispatcher
from kerchief.stage.options import ProcessOptions
from kerchief.stage.prepare import iter_frame_records, prepare_session

def overloads():
    return {f"{name}.{key}": len(value.overloads)
            for name, module in list(sys.modules.items()) if name.startswith("kerchief")
            for key, value in list(vars(module).items()) if isinstance(value, CPUDispatcher)}

options = ProcessOptions()
prepared = prepare_session(sys.argv[1], options)
loaded, before = {}, overloads()
for record in iter_frame_records(prepared, options, workers=0):
    now = overloads()
    grew = sorted(k for k, n in now.items() if n != before.get(k, 0))
    if grew:
        loaded[record.frame.index] = grew
    before = now
print(json.dumps(loaded))
"""


def test_no_frame_after_the_first_loads_compiled_code(small_twin_session):
    out = subprocess.run(
        [sys.executable, "-c", LOADS_PER_FRAME, str(small_twin_session)],
        capture_output=True, text=True, check=True, timeout=600,
    )  # fmt: skip
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    assert "0" in loaded  # the check sees loading (the first frame does load)
    assert {k: v for k, v in loaded.items() if k != "0"} == {}


def _records(session) -> list:
    options = ProcessOptions()
    prepared = prepare_session(session, options)
    return list(iter_frame_records(prepared, options, workers=0))


def test_loading_the_kernels_early_changes_no_value(small_twin_session, monkeypatch):
    early = _records(small_twin_session)
    monkeypatch.setattr(ClassicalTracker, "_load_kernels", lambda self, frame: None)
    monkeypatch.setattr(IncrementalSimulator, "_load_kernels", lambda self: None)
    late = _records(small_twin_session)
    assert len(early) == len(late) > 10
    for a, b in zip(early, late, strict=True):
        assert np.array_equal(a.mask, b.mask)
        assert a.values.keys() == b.values.keys()
        for key, value in a.values.items():
            other = b.values[key]
            same = value == other or (
                isinstance(value, float) and math.isnan(value) and math.isnan(other)
            )
            assert same, (a.frame.index, key, value, other)
    assert any(math.isfinite(r.values["sim_unfolding"]) for r in early)
