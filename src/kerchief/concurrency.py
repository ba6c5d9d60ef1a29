"""The one in-order parallel map: ``fn`` over a stream in worker threads, results in order.

For work that releases the GIL (compiled registration, image decoding, encoding and
writing): the stage decodes and registers frames ahead with it, the twin writes frames with
it.
"""

from __future__ import annotations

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
