"""Masks on disk: bit-packed, compressed ``.npz`` chunks written atomically, read back lazily.

Layout of a mask folder (``derived/masks/`` of a session)::

    masks.json              {"format": "kerchief-masks", "version": 1, "chunk_frames": N,
                             "height": H, "width": W, "frames": total, "chunks": [...],
                             "segmenter": {...}, "complete": true}
    chunk-000000.npz        index (int64), t_ns (int64), bits (uint8, packbits of
                            the (n, H, W) masks), shape (3,)

A writer builds the new folder beside the old one (``.masks.PID-staging``) and swaps it
into place only at :meth:`MaskWriter.close`: until then the old masks stay whole, and a
killed run leaves the old folder plus a staging folder the next writer removes.
:meth:`MaskWriter.abort` discards the new masks. Within the staging folder every file is
written to a temp name and renamed, and ``masks.json`` is rewritten after each chunk.
Chunks are packed, compressed and written by one writer thread, in order, while the
caller adds the next masks.
This module does file I/O on a folder it is given; it knows nothing about sessions.
"""

from __future__ import annotations

import json
import os
import shutil
import zipfile
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from kerchief.errors import DataError
from kerchief.fileio.atomic import (
    atomic_path,
    atomic_write_text,
    dir_leftovers,
    staging_dir,
    swap_dir,
)

MANIFEST = "masks.json"
FORMAT = "kerchief-masks"
VERSION = 1


# Deflate level 1: packed mask bits are long runs, which it compresses to ~1.5x level 6's
# size (~1.3 kB a 640x480 frame) in ~0.4x its time; the chunks are compressed beside the
# stage's workers, so that CPU is the stage's
CHUNK_DEFLATE_LEVEL = 1


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez_compressed``'s file (a zip of ``NAME.npy`` members, deflated, what
    ``np.load`` reads) at :data:`CHUNK_DEFLATE_LEVEL`."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=CHUNK_DEFLATE_LEVEL) as z:
        for key, value in arrays.items():
            with z.open(f"{key}.npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)


class MaskWriter:
    """Accumulates up to ``chunk_frames`` masks in memory, then writes one chunk."""

    def __init__(
        self, folder: str | os.PathLike, chunk_frames: int = 100, meta: dict | None = None
    ):
        if chunk_frames < 1:
            raise DataError(f"chunk_frames must be >= 1, got {chunk_frames}")
        self.target = Path(folder)
        self.chunk_frames = chunk_frames
        self.meta = dict(meta or {})
        self.chunks: list[str] = []
        self.frames = 0
        self.shape: tuple[int, int] | None = None
        self._index: list[int] = []
        self._t_ns: list[int] = []
        self._masks: list[np.ndarray] = []
        self._pool: ThreadPoolExecutor | None = None  # the chunk writer, from the first chunk
        self._pending: Future | None = None
        self._finished = False
        if self.target.exists() and not self.target.is_dir():
            raise DataError(f"{self.target}: exists and is not a folder")
        self.target.parent.mkdir(parents=True, exist_ok=True)
        for leftover, _ in dir_leftovers(self.target):  # a killed writer's; masks are redone
            shutil.rmtree(leftover, ignore_errors=True)
        self.folder = staging_dir(self.target)
        shutil.rmtree(self.folder, ignore_errors=True)
        self.folder.mkdir()
        self._done = False
        self._write_manifest(complete=False)

    def add(self, index: int, t_ns: int, mask: np.ndarray) -> None:
        if self._finished:
            raise DataError("masks added after the writer was finished")
        mask = np.asarray(mask, bool)
        if self.shape is None:
            self.shape = (int(mask.shape[0]), int(mask.shape[1]))
        elif mask.shape != self.shape:
            raise DataError(f"mask of frame {index} is {mask.shape}, earlier ones {self.shape}")
        self._index.append(int(index))
        self._t_ns.append(int(t_ns))
        self._masks.append(mask)
        if len(self._masks) >= self.chunk_frames:
            self._flush()

    def finish(self) -> None:
        """No more masks: the last chunk and the complete ``masks.json`` are handed to the
        writer thread (:meth:`close` waits for them and swaps the folder in), so the
        caller's remaining work overlaps their compression and fsync."""
        if self._finished:
            return
        self._flush()
        self._finished = True
        if self._pool is None:  # no chunk was ever written: the manifest on this thread
            self._write_manifest(complete=True)
            return
        self._pending = self._pool.submit(self._after, self._pending)

    def _after(self, chunk: Future | None) -> None:
        if chunk is not None:
            chunk.result()  # the same thread ran it: done, or its error raised here
        self._write_manifest(complete=True)

    def _flush(self) -> None:
        """Hand the chunk to the writer thread (packing and compressing ~100 masks is ~0.1 s
        of zlib, which releases the GIL: the caller goes on with the next frames). One
        chunk at a time: the previous one is waited for first (its error raised here)."""
        self._wait()
        if not self._masks:
            return
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="kerchief-masks")
        chunk = (self._index, self._t_ns, self._masks)
        self._index, self._t_ns, self._masks = [], [], []
        self._pending = self._pool.submit(self._write_chunk, *chunk)

    def _wait(self) -> None:
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def _write_chunk(self, index: list[int], t_ns: list[int], masks: list[np.ndarray]) -> None:
        stack = np.stack(masks)
        count = len(masks)
        masks.clear()  # the frames' masks freed at once (the pool holds the list till done)
        bits, shape = np.packbits(stack, axis=None), stack.shape
        del stack  # while the caller fills the next chunk: at most one unpacked stack
        name = f"chunk-{len(self.chunks):06d}.npz"
        arrays = {"index": np.asarray(index, np.int64), "t_ns": np.asarray(t_ns, np.int64),
                  "bits": bits, "shape": np.asarray(shape, np.int64)}  # fmt: skip
        with atomic_path(self.folder / name) as path:
            _write_npz(path, arrays)
        self.chunks.append(name)
        self.frames += count
        self._write_manifest(complete=False)

    def _write_manifest(self, complete: bool) -> None:
        doc = {
            "format": FORMAT,
            "version": VERSION,
            "chunk_frames": self.chunk_frames,
            "height": self.shape[0] if self.shape else None,
            "width": self.shape[1] if self.shape else None,
            "frames": self.frames,
            "chunks": self.chunks,
            "complete": complete,
            **self.meta,
        }
        atomic_write_text(self.folder / MANIFEST, json.dumps(doc, indent=1))

    def close(self) -> None:
        """Write the last chunk and swap the new folder in place of the old one."""
        if self._done:
            return
        try:
            self.finish()
            self._wait()
        finally:
            self._stop_writer()
        swap_dir(self.folder, self.target)
        self._done = True

    def abort(self) -> None:
        """Discard the masks written so far; the old folder stays as it was."""
        if not self._done:
            self._done = True
            self._stop_writer()  # a chunk still being written finishes first
            shutil.rmtree(self.folder, ignore_errors=True)

    def _stop_writer(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        self._pending = None


def read_mask_manifest(folder: str | os.PathLike) -> dict:
    path = Path(folder) / MANIFEST
    if not path.is_file():
        raise DataError(f"{folder}: no {MANIFEST}; run 'kerchief segment' first")
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DataError(f"{path}: not valid JSON ({exc})") from exc
    if doc.get("format") != FORMAT or doc.get("version") != VERSION:
        raise DataError(f"{path}: not a kerchief mask folder of version {VERSION}")
    return doc


def iter_masks(folder: str | os.PathLike) -> Iterator[tuple[int, int, np.ndarray]]:
    """Yield (frame index, t_ns, bool mask) in order, one chunk in memory at a time."""
    doc = read_mask_manifest(folder)
    for name in doc["chunks"]:
        try:
            with np.load(Path(folder) / name) as z:
                shape = tuple(int(v) for v in z["shape"])
                masks = np.unpackbits(z["bits"], count=int(np.prod(shape))).reshape(shape)
                index, t_ns = z["index"], z["t_ns"]
        except (OSError, KeyError, ValueError) as exc:
            raise DataError(f"{Path(folder) / name}: unreadable mask chunk ({exc})") from exc
        for i, t, m in zip(index, t_ns, masks, strict=True):
            yield int(i), int(t), m.astype(bool)
