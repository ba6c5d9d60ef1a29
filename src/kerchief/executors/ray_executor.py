"""Run one function over many items on a Ray cluster: as tasks, or through stateful actors.

:func:`map_tasks` makes each call a Ray task (retried by Ray when its worker dies,
``max_retries``); :func:`map_actors` streams items through a pool of actors that each
build an expensive state once (a loaded model) and call a function with it per item. Both
yield ``(item, result)`` in completion order; an item whose worker died more often than
the retries allow comes back as a :class:`~kerchief.executors.local.WorkerDied`. A task
that raised re-raises here (a :class:`~kerchief.errors.KerchiefError` as itself).
What the function does is the caller's business (kerchief.batch.run, sweeps).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from kerchief.errors import ConfigError, KerchiefError, MissingDependencyError
from kerchief.executors.local import WorkerDied

DEFAULT_MAX_RETRIES = 3
# CPU-only actors on one machine (each a loaded model) fight over the same cores.
MAX_CPU_ACTORS = 2


def import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise MissingDependencyError("ray", "ray", "the Ray executor") from exc
    return ray


class RayConnection:
    """``ray.init`` for the duration of a batch; a cluster already connected is reused.

    ``address=None`` starts a private local cluster (shut down afterwards); ``"auto"`` or
    ``"ray://host:port"`` / ``"host:port"`` joins an existing one, as Ray understands it.
    """

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        self.ray = import_ray()
        # "none" (as the CLI's --address help offers) means a private local cluster too
        self.address = None if address is None or address.lower() in ("none", "local") else address
        self.num_cpus = num_cpus
        self.started = False

    def __enter__(self) -> Any:
        ray = self.ray
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"logging_level": logging.WARNING}
            if self.address is None:
                # a throwaway local cluster: no dashboard, and at most num_cpus workers
                kwargs.update(include_dashboard=False, num_cpus=self.num_cpus)
            try:
                ray.init(address=self.address, **kwargs)
            except ConnectionError as exc:
                raise ConfigError(f"cannot reach a Ray cluster at {self.address!r}: {exc}") from exc
            self.started = True
        return ray

    def __exit__(self, *exc: object) -> None:
        if self.started:
            self.ray.shutdown()


def _result(ray: Any, ref: Any, max_retries: int) -> Any:
    """The task's value; a dead worker -> WorkerDied; a raised error -> re-raised."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        cause = exc.as_instanceof_cause()
        if isinstance(cause, KerchiefError):
            raise cause from None
        raise
    except ray.exceptions.RayError as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return WorkerDied(max_retries + 1, reason, "Ray worker")


def _call(fn: Callable[[Any], Any], item: Any) -> Any:
    return fn(item)


def map_tasks(
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    *,
    address: str | None = None,
    num_cpus: int | None = None,
    max_retries: int = DEFAULT_MAX_RETRIES,
) -> Iterator[tuple[Any, Any]]:
    """``(item, fn(item))`` for every item, each call one Ray task, in completion order."""
    if max_retries < 0:
        raise ConfigError(f"max_retries must be >= 0, got {max_retries}")
    with RayConnection(address, num_cpus) as ray:
        task = ray.remote(num_cpus=1, max_retries=max_retries)(_call)
        fn_ref = ray.put(fn)
        refs = {task.remote(fn_ref, item): k for k, item in enumerate(items)}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield items[refs[ready[0]]], _result(ray, ready[0], max_retries)


def actor_count(ray: Any, items: int, actors: int | None) -> tuple[int, float]:
    """(actors, GPUs per actor): one per GPU when the cluster has GPUs, else a small pool."""
    gpus = int(ray.cluster_resources().get("GPU", 0))
    if actors is not None:
        if actors < 1:
            raise ConfigError(f"the number of Ray actors must be at least 1, got {actors}")
        return min(actors, items), 1.0 if gpus else 0.0
    if gpus:
        return min(gpus, items), 1.0
    cpus = int(ray.cluster_resources().get("CPU", 1))
    return max(1, min(items, MAX_CPU_ACTORS, cpus)), 0.0


def map_actors(
    make_state: Callable[[], Any],
    fn: Callable[[Any, Any], Any],
    items: Sequence[Any],
    *,
    address: str | None = None,
    num_cpus: int | None = None,
    max_retries: int = DEFAULT_MAX_RETRIES,
    actors: int | None = None,
) -> Iterator[tuple[Any, Any]]:
    """``(item, fn(state, item))`` for every item, through a pool of actors that each call
    ``make_state()`` once (one actor per GPU when the cluster has GPUs, else a small CPU
    pool); an actor that dies is replaced for the items still to come."""
    if max_retries < 0:
        raise ConfigError(f"max_retries must be >= 0, got {max_retries}")
    with RayConnection(address, num_cpus) as ray:
        count, gpus = actor_count(ray, len(items), actors)

        @ray.remote(num_gpus=gpus, max_restarts=max_retries, max_task_retries=max_retries)
        class StatefulActor:
            def __init__(self) -> None:
                self.state = make_state()

            def run(self, item: Any) -> Any:
                return fn(self.state, item)

            def pid(self) -> int:
                return os.getpid()

        pool = [StatefulActor.remote() for _ in range(count)]
        queue = list(reversed(range(len(items))))
        busy: dict[Any, tuple[int, Any]] = {}

        def submit(actor: Any) -> None:
            if queue:
                k = queue.pop()
                busy[actor.run.remote(items[k])] = (k, actor)

        try:
            for actor in pool:
                submit(actor)
            while busy:
                ready, _ = ray.wait(list(busy), num_returns=1)
                k, actor = busy.pop(ready[0])
                result = _result(ray, ready[0], max_retries)
                if isinstance(result, WorkerDied):  # the actor is gone for good
                    actor = StatefulActor.remote()
                    pool.append(actor)
                submit(actor)
                yield items[k], result
        finally:
            for actor in pool:
                ray.kill(actor)
