"""``kerchief batch --executor ray``: the same per-session work, scheduled by Ray.

Each session is one Ray task running :func:`kerchief.batch.run._run_one`, the local
runner's own worker body, so outputs, the hash-based skip (``--resume``), the clean-up of
temp files a killed attempt left behind and the per-session error reporting are the same
code as the local pool's. Ray adds retries: a task whose worker process dies is run again
(``max_retries``), and because every output is written atomically and stale temp files are
removed before a session starts, the retry leaves nothing partial behind.

With ``segmenter="sam2"`` the model lives in Ray actors, each holding one loaded predictor
(one actor per GPU when the cluster has GPUs, else a small CPU pool), and sessions stream
through them one at a time, so weights load once per actor, not once per session.
Sessions must lie on a path every Ray worker can read (shared storage).
"""

from __future__ import annotations

import dataclasses
import functools
import os
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from kerchief.batch.run import BatchResult, _checked_dirs, _outcome, _run_one
from kerchief.executors.ray_executor import DEFAULT_MAX_RETRIES, map_actors, map_tasks


def _build_segmenter(options: dict[str, Any]) -> Any:
    from kerchief.stage.options import ProcessOptions, make_segmenter

    return make_segmenter(ProcessOptions(**options))


def _run_with_segmenter(
    process: Callable[..., dict], options: dict[str, Any], resume: bool, segmenter: Any,
    session_dir: str,
) -> Any:  # fmt: skip
    """One session through an actor's loaded segmenter, told the session's length."""
    from kerchief.capture.session_reader import SessionReader

    if hasattr(segmenter, "config") and hasattr(segmenter.config, "num_frames"):
        frames = len(SessionReader(session_dir).timestamps()[0])
        segmenter.config = dataclasses.replace(segmenter.config, num_frames=frames)
    bound = functools.partial(process, prebuilt_segmenter=segmenter)
    return _run_one(bound, session_dir, options, resume)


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
    """:func:`kerchief.batch.run.run_batch` on Ray; same outcomes, same order.

    ``use_actors`` (default: only for the SAM-2 segmenter) streams sessions through actors
    that each build the segmenter once; ``process`` must then accept a
    ``prebuilt_segmenter=`` keyword (``process_session`` does). ``address``: None starts a
    private local cluster of ``num_cpus`` CPUs; ``"auto"`` or ``"host:port"`` joins one.
    """
    dirs = _checked_dirs(session_dirs)
    if use_actors is None:
        use_actors = options.get("segmenter") == "sam2"
    where = {"address": address, "num_cpus": num_cpus, "max_retries": max_retries}
    if use_actors:
        stream = map_actors(
            functools.partial(_build_segmenter, options),
            functools.partial(_run_with_segmenter, process, options, resume),
            dirs, actors=actors, **where,
        )  # fmt: skip
    else:
        work = functools.partial(_run_one, process, options=options, resume=resume)
        stream = map_tasks(work, dirs, **where)
    wrap = progress or (lambda it: it)
    outcomes = {o.session: o for o in wrap(_outcome(d, r) for d, r in stream)}
    return BatchResult([outcomes[d] for d in dirs])
