"""The generated kernels' cache folder keeps only the most recently used kernels."""

from __future__ import annotations

import os

from kerchief.sim import SimParams
from kerchief.sim.kernel_fused import KEEP_KERNELS, fused_kernels, kernel_dir, prune_kernels


def _stale(folder, n):
    """n kernel files (and Numba cache files of each) last used 1..n days ago."""
    (folder / "__pycache__").mkdir(parents=True, exist_ok=True)
    names = []
    for k in range(n):
        name = f"kerchief_fused_{k:016x}"
        files = [folder / f"{name}.py", folder / "__pycache__" / f"{name}.fused_steps-9.py311.nbi",
                 folder / "__pycache__" / f"{name}.fused_steps-9.py311.1.nbc"]  # fmt: skip
        for f in files:
            f.write_text("#")
            t = 1_700_000_000 - 86_400 * (k + 1)
            os.utime(f, (t, t))
        names.append(name)
    return names


def test_pruning_keeps_the_most_recently_used_and_drops_their_numba_cache(tmp_path):
    names = _stale(tmp_path, 5)
    (tmp_path / "other.py").write_text("#")  # not a generated kernel: left alone
    assert sorted(prune_kernels(tmp_path, keep=2)) == sorted(names[2:])
    left = sorted(f.name for f in tmp_path.rglob("*") if f.is_file())
    assert left == sorted([f"{n}{ext}" for n in names[:2] for ext in
                           (".py", ".fused_steps-9.py311.nbi", ".fused_steps-9.py311.1.nbc")]
                          + ["other.py"])  # fmt: skip


def test_a_newly_generated_kernel_prunes_the_stale_ones(tmp_path, monkeypatch):
    monkeypatch.setenv("KERCHIEF_KERNEL_DIR", str(tmp_path))
    assert kernel_dir() == tmp_path
    stale = _stale(tmp_path, KEEP_KERNELS + 4)
    si, sj, _ = SimParams(bending_springs=False).springs
    fused_kernels(si[::-1], sj[::-1], 8, 24)  # a topology and width no other test generates
    kept = sorted(f.stem for f in tmp_path.glob("kerchief_fused_*.py"))
    assert len(kept) == KEEP_KERNELS
    new = [k for k in kept if k not in stale]
    assert len(new) == 1  # the new one, and the most recently used stale ones
    assert set(kept) - set(new) == set(stale[: KEEP_KERNELS - 1])
