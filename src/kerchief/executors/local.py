"""Run one function over many items in local worker processes, surviving a worker's death.

:func:`map_processes` yields ``(item, result)`` pairs in completion order. A worker killed
from outside (the OOM killer, ``kill -9``) breaks a ``ProcessPoolExecutor`` and with it
every call in flight; the items that were in flight are then run again one at a time,
each in a fresh single-worker pool, so the item that kills its worker again is the one
reported (as a :class:`WorkerDied`) and the others finish normally.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, TypeVar

from kerchief.errors import ConfigError

T = TypeVar("T")


@dataclass(frozen=True)
class WorkerDied:
    """The result of an item whose worker process died ``attempts`` times running it."""

    attempts: int
    reason: str
    worker: str = "worker process"

    def describe(self) -> str:
        return f"{self.worker} died {self.attempts} time(s) running it ({self.reason})"


def _context():
    # spawn, not fork: the parent may already run OpenMP threads (Numba, torch), and a
    # forked child of such a process aborts ("fork() called from a process already
    # using GNU OpenMP").
    return multiprocessing.get_context("spawn")


def _run_isolated(fn: Callable[[T], Any], item: T) -> Any:
    """``fn(item)`` alone in a fresh worker: a second death is this item's own."""
    with ProcessPoolExecutor(max_workers=1, mp_context=_context()) as pool:
        try:
            return pool.submit(fn, item).result()
        except BrokenProcessPool as exc:
            return WorkerDied(2, str(exc) or "the worker process was killed")


def map_processes(
    fn: Callable[[T], Any], items: Sequence[T], jobs: int = 1
) -> Iterator[tuple[T, Any]]:
    """``(item, fn(item))`` for every item, in completion order; ``fn`` must be picklable
    (a module-level function or a ``functools.partial`` of one) and should not raise.

    ``jobs == 1`` runs in this process. A dead worker's items come back as
    :class:`WorkerDied` results after one isolated retry each.
    """
    if jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {jobs}")
    if jobs == 1 or len(items) <= 1:
        for item in items:
            yield item, fn(item)
        return
    pending = list(range(len(items)))
    suspects: list[int] = []
    with ProcessPoolExecutor(max_workers=min(jobs, len(items)), mp_context=_context()) as pool:
        futures = {pool.submit(fn, items[k]): k for k in pending}
        while futures:
            done, _ = wait(futures, return_when=FIRST_COMPLETED)
            for future in done:
                k = futures.pop(future)
                try:
                    result = future.result()
                except BrokenProcessPool:
                    suspects.append(k)
                    continue
                yield items[k], result
            if suspects:  # the pool is broken: what is still in flight is a suspect too
                suspects.extend(futures.values())
                futures.clear()
    for k in suspects:
        yield items[k], _run_isolated(fn, items[k])
