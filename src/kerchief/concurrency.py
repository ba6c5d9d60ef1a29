"""The one in-order parallel map: ``fn`` over a stream in worker threads, results in order.

For work that releases the GIL (compiled registration, image encoding and writing): the
measuring stage registers frames ahead with it, the twin writes frames with it.
"""

from __future__ import annotations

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
) -> Iterator[R]:
    """``fn(item)`` for each item, in the items' order, by ``workers`` threads. At most
    ``ahead`` (default ``2 * workers``) items are in flight; a finished head is yielded at
    once, so an error surfaces at the next item. Leaving early (an error, Ctrl-C in
    ``items``, the consumer stopping) still runs and waits for every item submitted.
    """
    if workers < 1:
        raise ConfigError(f"workers must be at least 1, got {workers}")
    limit = ahead if ahead is not None else 2 * workers
    if limit < 1:
        raise ConfigError(f"ahead must be at least 1, got {limit}")
    pending: deque[Future] = deque()
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix=name) as pool:
        for item in items:
            pending.append(pool.submit(fn, item))
            while len(pending) >= limit or (pending and pending[0].done()):
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()
