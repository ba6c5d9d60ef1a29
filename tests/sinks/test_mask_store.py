"""The mask writer packs and compresses chunks in a thread of its own: what it writes reads
back as the masks added, in order, and a failed chunk surfaces at the caller, leaving the
old masks whole."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from kerchief.errors import DataError
from kerchief.sinks.mask_store import MaskWriter, iter_masks, read_mask_manifest


def _masks(n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.random((7, 13)) < 0.4 for _ in range(n)]  # 91 px: not whole bytes a mask


def test_chunks_written_by_the_writer_thread_read_back_in_order(tmp_path):
    masks = _masks(11, 0)
    w = MaskWriter(tmp_path / "masks", chunk_frames=3)
    for k, m in enumerate(masks):
        w.add(10 + k, 1000 * k, m)
    w.finish()  # the last, short chunk and the manifest handed over; close waits for them
    with pytest.raises(DataError, match="after the writer was finished"):
        w.add(99, 0, masks[0])
    w.close()
    doc = read_mask_manifest(tmp_path / "masks")
    assert doc["complete"] and doc["frames"] == 11 and len(doc["chunks"]) == 4
    back = list(iter_masks(tmp_path / "masks"))
    assert [(i, t) for i, t, _ in back] == [(10 + k, 1000 * k) for k in range(11)]
    assert all(np.array_equal(m, b) for m, (_, _, b) in zip(masks, back, strict=True))
    # each chunk is the npz NumPy's own loader reads: its members, packed bits and shape
    with np.load(tmp_path / "masks" / doc["chunks"][0]) as z:
        assert sorted(z.files) == ["bits", "index", "shape", "t_ns"]
        assert list(z["index"]) == [10, 11, 12] and list(z["shape"]) == [3, 7, 13]
        assert np.array_equal(
            np.unpackbits(z["bits"])[: 3 * 91].reshape(3, 7, 13), np.stack(masks[:3])
        )


def test_a_chunk_that_cannot_be_written_fails_the_writer_and_keeps_the_old_masks(tmp_path):
    old = MaskWriter(tmp_path / "masks", chunk_frames=4)
    for k, m in enumerate(_masks(4, 1)):
        old.add(k, k, m)
    old.close()
    w = MaskWriter(tmp_path / "masks", chunk_frames=2)
    shutil.rmtree(w.folder)  # a file where the staging folder was: the thread's write fails
    w.folder.write_text("not a folder")
    with pytest.raises(OSError):
        for k, m in enumerate(_masks(6, 2)):
            w.add(k, k, m)
        w.close()
    w.abort()
    assert [i for i, _, _ in iter_masks(tmp_path / "masks")] == [0, 1, 2, 3]
