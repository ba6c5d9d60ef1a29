"""What the hostile-input tests share: an audit hook that records every ``open`` outside a
folder, the one-line check, and a tiny TUM image folder."""

from __future__ import annotations

import contextlib
import io
import json
import os
import sys
from pathlib import Path

import cv2
import numpy as np

from kerchief.cli import main

_AUDIT: dict = {"outside": None, "opened": []}
WATCHED = ("/dev/zero", "/dev/random", "/etc/passwd")  # never a session's or a rig's file


def _audit(event: str, args: tuple) -> None:
    if event != "open" or _AUDIT["outside"] is None:
        return
    path = args[0]
    if isinstance(path, int):
        return
    with contextlib.suppress(TypeError, ValueError, OSError):
        real = os.path.realpath(os.fsdecode(path))
        if any(real.startswith(o) for o in _AUDIT["outside"]) or real in WATCHED:
            _AUDIT["opened"].append(real)


sys.addaudithook(_audit)


def run(argv: list[str], *outside: Path) -> tuple[int, str, str, list[str]]:
    """``kerchief ARGV`` in-process: (exit code, stdout, stderr, files opened in ``outside``
    folders or :data:`WATCHED`, symlinks resolved)."""
    out, err = io.StringIO(), io.StringIO()
    _AUDIT["outside"] = [os.path.realpath(o) + os.sep for o in outside]
    _AUDIT["opened"] = []
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(argv)
    finally:
        _AUDIT["outside"] = None
    return code, out.getvalue(), err.getvalue(), list(_AUDIT["opened"])


def one_line(code: int, err: str) -> str:
    """The promise for bad input: exit 2, one line on stderr, no traceback."""
    lines = err.strip().splitlines()
    assert code == 2, (code, err)
    assert len(lines) == 1 and lines[0].startswith("kerchief"), err
    return lines[0]


def exit_0_json(code: int, out: str, err: str) -> dict:
    assert code == 0, err
    return json.loads(out)


def image_folder(
    root: Path, n: int = 6, w: int = 32, h: int = 24, depth_bits: int = 16, noise: bool = False
) -> Path:
    """A TUM-layout folder (rgb/, depth/, rgb.txt, depth.txt) of ``n`` frames at 30 fps: a
    bright square on a plane 1 m away."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    color = np.full((h, w, 3), 40, np.uint8)
    color[h // 4 : 3 * h // 4, w // 4 : 3 * w // 4] = 220
    depth = np.full((h, w), 5000, np.uint16) if depth_bits == 16 else np.full((h, w), 50, np.uint8)
    rgb, dep = ["# colour images\n"], ["# depth images\n"]
    rng = np.random.default_rng(0)
    for i in range(n):
        t = f"{100 + i / 30:.6f}"
        c = color ^ rng.integers(0, 32, color.shape, np.uint8) if noise else color
        cv2.imwrite(str(root / "rgb" / f"{t}.png"), c)
        cv2.imwrite(str(root / "depth" / f"{t}.png"), depth)
        rgb.append(f"{t} rgb/{t}.png\n")
        dep.append(f"{t} depth/{t}.png\n")
    (root / "rgb.txt").write_text("".join(rgb))
    (root / "depth.txt").write_text("".join(dep))
    return root
