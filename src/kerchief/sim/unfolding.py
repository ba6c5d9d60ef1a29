"""Unfolding: the area of the cloth's projection on the rotation plane / the unfolded area.

The cloth is the particle model's fan: 8 triangles (apex, particle i, particle i + 1), the
apex being the fingertip contact (the twin renders exactly this fan). Its projection is
the *union* of the projected triangles, so a cloth that folds over itself counts each
covered point once, as a camera sees it — not the signed shoelace area of the 8 particles,
which cancels where the outline crosses itself. Every triangle holds the apex, so the union
is star-shaped about it: between consecutive "breakpoint" angles (the particles' directions
and the crossings of any two edges' lines) one edge is the farthest, and the union is the
sum of exact triangles under those edges. ``overlap`` is the area covered twice or more
(sum of the triangles' areas minus the union): a folded frame.

:func:`fan_union_area` takes a compiled shortcut for the usual, unfolded frame: when every
triangle turns the same way about the apex and the ring winds round it exactly once, the
triangles tile their union, which is then the sum of their areas (overlap 0). Only the
frames it cannot certify go through :func:`fan_union_area_numpy`, the reference.
"""

from __future__ import annotations

import numba as nb
import numpy as np

# a frame is folded when this fraction of the unfolded area is covered more than once
FOLDED_OVERLAP_FRACTION = 0.01


def signed_polygon_area(xy: np.ndarray) -> np.ndarray:
    """Signed area of polygons ``xy`` (..., n, 2), vertices in order (counter-clockwise > 0)."""
    pts = np.asarray(xy, dtype=float)
    x, y = pts[..., 0], pts[..., 1]
    return 0.5 * np.sum(x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y, axis=-1)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


@nb.njit(cache=True, error_model="numpy")
def _tiled_fans(ring, apex, area):
    """Per fan k of ``ring`` (N, n, 2), ``apex`` (N, 2): whether its triangles tile their
    union (all of one orientation, winding number 1), and then the union area in ``area``."""
    m = ring.shape[0]
    n = ring.shape[1]
    ok = np.zeros(m, np.bool_)
    for k in range(m):
        ax, ay = apex[k, 0], apex[k, 1]
        pos = 0
        neg = 0
        ups = 0
        downs = 0
        tri = 0.0
        for i in range(n):
            j = i + 1 if i + 1 < n else 0
            px, py = ring[k, i, 0] - ax, ring[k, i, 1] - ay
            qx, qy = ring[k, j, 0] - ax, ring[k, j, 1] - ay
            c = px * qy - py * qx
            tri += c
            pos += c > 0.0
            neg += c < 0.0
            # an edge turning one way crosses the line y = 0 only on the ray x > 0 when it
            # goes up (counter-clockwise) or down (clockwise): those crossings count windings
            ups += (py < 0.0) & (qy >= 0.0)
            downs += (py >= 0.0) & (qy < 0.0)
        if pos == n and ups == 1:
            ok[k] = True
            area[k] = 0.5 * tri
        elif neg == n and downs == 1:
            ok[k] = True
            area[k] = -0.5 * tri
    return ok


def fan_union_area(ring_xy: np.ndarray, apex_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(union area, overlap area) of the triangles (apex, ring i, ring i + 1);
    ``ring_xy`` (..., n, 2), ``apex_xy`` (..., 2), any units (areas in their square)."""
    ring = np.asarray(ring_xy, dtype=float)
    apex = np.broadcast_to(np.asarray(apex_xy, dtype=float), (*ring.shape[:-2], 2))
    shape = ring.shape[:-2]
    flat_ring = np.ascontiguousarray(ring.reshape(-1, *ring.shape[-2:]))
    flat_apex = np.ascontiguousarray(apex.reshape(-1, 2))
    union = np.empty(flat_ring.shape[0])
    ok = _tiled_fans(flat_ring, flat_apex, union)
    overlap = np.zeros_like(union)
    rest = ~ok
    if rest.any():
        union[rest], overlap[rest] = fan_union_area_numpy(flat_ring[rest], flat_apex[rest])
    return union.reshape(shape), overlap.reshape(shape)


def fan_union_area_numpy(
    ring_xy: np.ndarray, apex_xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The reference of :func:`fan_union_area`: the breakpoint construction for any fan."""
    p = np.asarray(ring_xy, dtype=float) - np.asarray(apex_xy, dtype=float)[..., None, :]
    q = np.roll(p, -1, axis=-2)
    e = q - p  # edge i: p_i -> p_{i+1}
    tri2 = _cross(p, q)  # twice the signed triangle areas
    n = p.shape[-2]
    # breakpoints: particle directions and the crossings of every two edges' lines
    i, j = np.triu_indices(n, 1)
    den = _cross(e[..., i, :], e[..., j, :])
    with np.errstate(divide="ignore", invalid="ignore"):
        s = _cross(p[..., j, :] - p[..., i, :], e[..., j, :]) / den
    cross_pt = p[..., i, :] + s[..., None] * e[..., i, :]
    ang = np.concatenate(
        [np.arctan2(p[..., 1], p[..., 0]), np.arctan2(cross_pt[..., 1], cross_pt[..., 0])], -1
    )
    ang = np.where(np.isfinite(ang), ang, np.arctan2(p[..., :1, 1], p[..., :1, 0]))
    ang = np.sort(ang, axis=-1)
    a0 = ang
    a1 = np.concatenate([ang[..., 1:], ang[..., :1] + 2 * np.pi], -1)
    mid = 0.5 * (a0 + a1)
    d = np.stack([np.cos(mid), np.sin(mid)], -1)[..., :, None, :]  # (..., k, 1, 2)
    pe, qe, ee = p[..., None, :, :], q[..., None, :, :], e[..., None, :, :]
    t2 = tri2[..., None, :]
    # the direction lies inside triangle i's sector (strictly, the same side as its edges)
    inside = (_cross(pe, d) * t2 > 0) & (_cross(d, qe) * t2 > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        r_mid = np.where(inside, _cross(pe, ee) / _cross(d, ee), 0.0)
    best = np.argmax(r_mid, axis=-1)[..., None]  # (..., k, 1): the farthest edge per interval
    covered = np.take_along_axis(r_mid, best, -1)[..., 0] > 0
    pb = np.take_along_axis(p[..., None, :, :], best[..., None], -2)[..., 0, :]
    eb = np.take_along_axis(e[..., None, :, :], best[..., None], -2)[..., 0, :]
    num = _cross(pb, eb)

    def radius(phi: np.ndarray) -> np.ndarray:
        u = np.stack([np.cos(phi), np.sin(phi)], -1)
        with np.errstate(divide="ignore", invalid="ignore"):
            return num / _cross(u, eb)

    piece = 0.5 * radius(a0) * radius(a1) * np.sin(a1 - a0)
    union = np.sum(np.where(covered & np.isfinite(piece), piece, 0.0), axis=-1)
    overlap = np.maximum(0.5 * np.sum(np.abs(tri2), axis=-1) - union, 0.0)
    return union, overlap


def plane_fan(
    positions_m: np.ndarray, basis: np.ndarray, contact_m: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(ring, apex) of (..., 8, 3) world positions projected on the plane (rows e1, e2 of
    ``basis``); the apex is the contact (..., 3), or the particles' centroid without one."""
    b = np.asarray(basis)[:2].T
    ring = np.asarray(positions_m, dtype=float) @ b
    apex = ring.mean(axis=-2) if contact_m is None else np.asarray(contact_m, dtype=float) @ b
    return ring, apex


def particle_unfolding(
    positions_m: np.ndarray,
    basis: np.ndarray,
    unfolded_area_m2: float,
    contact_m: np.ndarray | None = None,
) -> np.ndarray:
    """Area of the union of the cloth fan's projection on the plane over the fully unfolded
    area (see the module). ``contact_m`` (..., 3): the fan's apex (None: the particles'
    centroid, the same area while the cloth is not folded). A flipped cloth counts like an
    upright one."""
    union, _ = fan_union_area(*plane_fan(positions_m, basis, contact_m))
    return union / unfolded_area_m2
