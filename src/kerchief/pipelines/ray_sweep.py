"""``kerchief sim sweep --executor ray``: one Ray task per grid point, rows in grid order.

A grid point is pure computation (no files), so a worker that dies is simply retried
(``max_retries``); the rows are those of the local sweep, because each point runs the
same :func:`kerchief.pipelines.simulate.sweep_point` with the same seeds.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

from kerchief.errors import KerchiefError
from kerchief.pipelines.ray_executor import DEFAULT_MAX_RETRIES, RayConnection


def map_points_ray(
    run_point: Callable[..., dict],
    points: Sequence[Mapping[str, str]],
    settings: Mapping[str, Any],
    *,
    address: str | None = None,
    num_cpus: int | None = None,
    max_retries: int = DEFAULT_MAX_RETRIES,
    on_done: Callable[[int], None] | None = None,
) -> list[dict]:
    """``[run_point(p, **settings) for p in points]``, each call a Ray task."""
    with RayConnection(address, num_cpus) as ray:
        task = ray.remote(num_cpus=1, max_retries=max_retries)(_call)
        settings_ref = ray.put(dict(settings))
        refs = [task.remote(run_point, dict(p), settings_ref) for p in points]
        position = {ref: k for k, ref in enumerate(refs)}
        rows: list[dict | None] = [None] * len(refs)
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            try:
                rows[position[ready[0]]] = ray.get(ready[0])
            except ray.exceptions.RayTaskError as exc:
                # a bad point is a bad input: re-raise the kerchief error it carried
                cause = exc.as_instanceof_cause()
                if isinstance(cause, KerchiefError):
                    raise cause from None
                raise
            if on_done is not None:
                on_done(1)
    return rows  # type: ignore[return-value]


def _call(run_point: Callable[..., dict], point: dict, settings: dict) -> dict:
    return run_point(point, **settings)
