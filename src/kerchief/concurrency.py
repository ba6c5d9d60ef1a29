"""The one in-order parallel map: ``fn`` over a stream in worker threads, results in order.

For work that releases the GIL (compiled registration, image decoding, encoding and
writing): the stage takes each frame through decoding, registration, segmentation and
measuring with it, the twin writes frames with it. :class:`Turns` gives its workers a
section that runs in the items' order (the stage's segmenter and wrist replay).
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

from kerchief.errors import ConfigError

T = TypeVar("T")
R = TypeVar("R")


def ordered_map(
    fn: Callable[[T], R],
    items: Iterable[T],
    workers: int = 1,
    ahead: int | None = None,
    name: str = "kerchief-worker",
    feeder: bool = False,
) -> Iterator[R]:
    """``fn(item)`` for each item, in the items' order, by ``workers`` threads. At most
    ``ahead`` (default ``2 * workers``) items are in flight; a finished head is yielded at
    once, so an error surfaces at the next item. Leaving early (an error, Ctrl-C in
    ``items``, the consumer stopping) still runs and waits for every item submitted.

    ``feeder``: ``items`` are read by a thread of its own (``<name>-feed``), which keeps
    ``ahead`` items in flight whatever the consumer is doing (decoding frames ahead of a
    stage that is busy elsewhere); an error reading them surfaces after the results of the
    items before it. Without, the consumer's thread reads the next item when it asks for a
    result.
    """
    if workers < 1:
        raise ConfigError(f"workers must be at least 1, got {workers}")
    limit = ahead if ahead is not None else 2 * workers
    if limit < 1:
        raise ConfigError(f"ahead must be at least 1, got {limit}")
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix=name) as pool:
        if feeder:
            yield from _fed(fn, items, pool, limit, f"{name}-feed")
            return
        pending: deque[Future] = deque()
        for item in items:
            pending.append(pool.submit(fn, item))
            while len(pending) >= limit or (pending and pending[0].done()):
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


_END = object()


def _fed(
    fn: Callable[[T], R], items: Iterable[T], pool: ThreadPoolExecutor, limit: int, name: str
) -> Iterator[R]:
    """:func:`ordered_map` with ``items`` read and submitted by a feeder thread: a slot per
    item in flight, freed when its result is handed to the consumer."""
    slots = threading.Semaphore(limit)
    submitted: queue.SimpleQueue = queue.SimpleQueue()  # futures in order, then _END or an error
    stop = threading.Event()

    def feed() -> None:
        try:
            source = iter(items)
            while True:
                while not slots.acquire(timeout=0.1):  # the slot first: none read early
                    if stop.is_set():
                        return
                if stop.is_set():
                    return
                item = next(source, _END)
                if item is _END:
                    break
                submitted.put(pool.submit(fn, item))
            submitted.put(_END)
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer, in order
            submitted.put(exc)

    thread = threading.Thread(target=feed, name=name, daemon=True)
    thread.start()
    try:
        while (got := submitted.get()) is not _END:
            if isinstance(got, BaseException):
                raise got
            result = got.result()
            slots.release()
            yield result
    finally:
        stop.set()
        # joined, not left running: a daemon thread still inside a compiled library when the
        # interpreter exits (an error on the first frame) aborts the process (exit 134)
        thread.join(timeout=10.0)


class TurnsEnded(RuntimeError):
    """A turn was not run: an earlier one raised, or the turns were ended."""


class Turns:
    """Sections numbered 0, 1, 2, ... that run one at a time in that order, whichever thread
    reaches each first: the in-order part of work :func:`ordered_map`'s workers do side by
    side (each worker takes its item's turn between the work before and after it).

    Every number must be taken, once (a worker whose work before failed still takes its
    turn, and raises inside it), or the later turns wait for ever. A section that raises
    ends the turns: the later ones raise :class:`TurnsEnded` instead of running, as they do
    after :meth:`end` (the consumer left: what is still in flight is not worked on).
    """

    def __init__(self) -> None:
        self._next = 0
        self._cond = threading.Condition()
        self._ended: str | None = None

    @contextlib.contextmanager
    def turn(self, k: int) -> Iterator[None]:
        with self._cond:
            self._cond.wait_for(lambda: self._next == k)
        try:
            if self._ended is not None:
                raise TurnsEnded(f"turn {k} not run: {self._ended}")
            yield
        except BaseException as exc:
            if self._ended is None:
                self._ended = f"turn {k} raised {type(exc).__name__}"
            raise
        finally:
            with self._cond:
                self._next = k + 1
                self._cond.notify_all()

    def end(self, why: str = "the turns were ended") -> None:
        """The turns not yet begun raise :class:`TurnsEnded` instead of running."""
        if self._ended is None:
            self._ended = why
