"""Run ``kerchief batch`` on a Ray cluster: the same per-session work, scheduled by Ray.

Each session is one Ray task wrapping :func:`kerchief.pipelines.batch._run_one`, the local
runner's own worker body, so outputs, the hash-based skip (``--resume``), the clean-up of
temp files a killed attempt left behind and the per-session error reporting are the same
code as the local process pool's. Ray adds retries: a task whose worker process dies is run
again (``max_retries``), and because every output is written atomically and stale temp
files are removed before a session starts, the retry leaves nothing partial behind.

With ``segmenter="sam2"`` the model lives in Ray actors, each holding one loaded
predictor (one actor per GPU when the cluster has GPUs, else a small CPU pool), and
sessions stream through them one at a time, so weights load once per actor, not once per
session. Sessions must lie on a path every Ray worker can read (shared storage).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

from kerchief.errors import ConfigError, MissingDependencyError
from kerchief.pipelines.batch import BatchResult, SessionOutcome, _run_one

DEFAULT_MAX_RETRIES = 3
# CPU-only SAM-2 actors on one machine fight over the same cores: keep the pool small.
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
        self.address = address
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


def _worker_death(session_dir: str, exc: BaseException, retries: int) -> SessionOutcome:
    """A task that Ray gave up on (its worker died more than ``retries`` times)."""
    reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return SessionOutcome(
        session_dir,
        "failed",
        error=f"Ray worker died {retries + 1} time(s) running this session: {reason}",
    )


def _as_completed(ray: Any, refs: dict[Any, str]) -> Iterator[tuple[str, Any]]:
    """Yield ``(session_dir, ref)`` in completion order."""
    pending = list(refs)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        yield refs[ready[0]], ready[0]


def _sam2_segmenter_actor(ray: Any, options: dict[str, Any], max_retries: int, num_gpus: float):
    """An actor class that builds the SAM-2 predictor once and processes sessions with it."""

    @ray.remote(num_gpus=num_gpus, max_restarts=max_retries, max_task_retries=max_retries)
    class SessionSegmenterActor:
        def __init__(self) -> None:
            from kerchief.pipelines.stages import ProcessOptions, make_segmenter

            self.segmenter = make_segmenter(ProcessOptions(**options))

        def run(self, process: Callable[..., dict], session_dir: str, resume: bool):
            return _run_one(_with_segmenter(process, self.segmenter), session_dir, options, resume)

        def pid(self) -> int:
            return os.getpid()

    return SessionSegmenterActor


def _with_segmenter(process: Callable[..., dict], segmenter: Any) -> Callable[..., dict]:
    """``process`` bound to a pre-built segmenter, told each session's length (SAM-2 uses it)."""
    import dataclasses

    from kerchief.capture.session_reader import SessionReader

    def run(session_dir: Path, **kwargs: Any) -> dict:
        if hasattr(segmenter, "config") and hasattr(segmenter.config, "num_frames"):
            frames = len(SessionReader(session_dir).timestamps()[0])
            segmenter.config = dataclasses.replace(segmenter.config, num_frames=frames)
        return process(session_dir, prebuilt_segmenter=segmenter, **kwargs)

    return run


def _actor_count(ray: Any, sessions: int, actors: int | None) -> tuple[int, float]:
    """(actors, GPUs per actor): one per GPU when the cluster has GPUs, else a small pool."""
    gpus = int(ray.cluster_resources().get("GPU", 0))
    if actors is not None:
        if actors < 1:
            raise ConfigError(f"the number of Ray actors must be at least 1, got {actors}")
        return min(actors, sessions), 1.0 if gpus else 0.0
    if gpus:
        return min(gpus, sessions), 1.0
    cpus = int(ray.cluster_resources().get("CPU", 1))
    return max(1, min(sessions, MAX_CPU_ACTORS, cpus)), 0.0


def run_batch_ray(
    session_dirs: Sequence[str | os.PathLike],
    process: Callable[..., dict[str, Any]],
    options: dict[str, Any],
    *,
    resume: bool = False,
    progress: Callable[[Iterable], Iterable] | None = None,
    address: str | None = None,
    num_cpus: int | None = None,
    max_retries: int = DEFAULT_MAX_RETRIES,
    use_actors: bool | None = None,
    actors: int | None = None,
) -> BatchResult:
    """:func:`kerchief.pipelines.batch.run_batch` on Ray; same outcomes, same order.

    ``use_actors`` (default: only for the SAM-2 segmenter) streams sessions through
    actors that each build the segmenter once; ``process`` must then accept a
    ``prebuilt_segmenter=`` keyword (``process_session`` does). ``num_cpus`` sizes a local cluster
    started here (ignored when joining one).
    """
    if max_retries < 0:
        raise ConfigError(f"max_retries must be >= 0, got {max_retries}")
    dirs = [str(Path(d)) for d in session_dirs]
    if len(set(dirs)) != len(dirs):
        raise ConfigError("the same session folder is listed twice")
    if use_actors is None:
        use_actors = options.get("segmenter") == "sam2"
    wrap = progress or (lambda it: it)
    outcomes: dict[str, SessionOutcome] = {}
    with RayConnection(address, num_cpus) as ray:
        stream = (
            _stream_through_actors(ray, dirs, process, options, resume, max_retries, actors)
            if use_actors
            else _stream_tasks(ray, dirs, process, options, resume, max_retries)
        )
        for outcome in wrap(stream):
            outcomes[outcome.session] = outcome
    return BatchResult([outcomes[d] for d in dirs])


def _stream_tasks(ray, dirs, process, options, resume, max_retries) -> Iterator[SessionOutcome]:
    # _run_one never raises, so only a dead worker (a system failure) triggers a retry.
    task = ray.remote(num_cpus=1, max_retries=max_retries)(_run_one)
    process_ref = ray.put(process)
    options_ref = ray.put(options)
    refs = {task.remote(process_ref, d, options_ref, resume): d for d in dirs}
    for d, ref in _as_completed(ray, refs):
        yield _get(ray, ref, d, max_retries)


def _get(ray: Any, ref: Any, session_dir: str, max_retries: int) -> SessionOutcome:
    try:
        return ray.get(ref)
    except ray.exceptions.RayError as exc:
        return _worker_death(session_dir, exc, max_retries)


def _stream_through_actors(
    ray, dirs, process, options, resume, max_retries, actors
) -> Iterator[SessionOutcome]:
    count, gpus = _actor_count(ray, len(dirs), actors)
    actor_cls = _sam2_segmenter_actor(ray, options, max_retries, gpus)
    pool = [actor_cls.remote() for _ in range(count)]
    queue = list(reversed(dirs))
    busy: dict[Any, tuple[str, Any]] = {}

    def submit(actor: Any) -> None:
        if queue:
            d = queue.pop()
            busy[actor.run.remote(process, d, resume)] = (d, actor)

    try:
        for actor in pool:
            submit(actor)
        while busy:
            ready, _ = ray.wait(list(busy), num_returns=1)
            d, actor = busy.pop(ready[0])
            outcome = _get(ray, ready[0], d, max_retries)
            if outcome.status == "failed" and outcome.error and "Ray worker died" in outcome.error:
                # the actor is gone for good: start a fresh one for the remaining sessions
                actor = actor_cls.remote()
                pool.append(actor)
            submit(actor)
            yield outcome
    finally:
        for actor in pool:
            ray.kill(actor)
