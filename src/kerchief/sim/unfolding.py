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

:func:`fan_union_area` is compiled, with a shortcut for the usual, unfolded frame: when
every triangle turns the same way about the apex and the ring winds round it exactly once,
the triangles tile their union, which is then the sum of their areas (overlap 0); other
frames take the breakpoint construction. :func:`fan_union_area_numpy` is its reference.
The kernels release the GIL: the measuring stage reads the simulator's unfolding in a thread
beside those decoding and measuring frames.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

# a frame is folded when this fraction of the unfolded area is covered more than once
FOLDED_OVERLAP_FRACTION = 0.01
# a crossing this far (in edge lengths) beyond an edge's ends still counts: a breakpoint
# too many only splits an interval, one too few could miss where the farthest edge changes
CROSS_SLACK = 1e-9


def signed_polygon_area(xy: np.ndarray) -> np.ndarray:
    """Signed area of polygons ``xy`` (..., n, 2), vertices in order (counter-clockwise > 0)."""
    pts = np.asarray(xy, dtype=float)
    x, y = pts[..., 0], pts[..., 1]
    return 0.5 * np.sum(x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y, axis=-1)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _tiled(p, area):
    """Whether the fan p (n, 2) about the origin tiles its union (all triangles of one
    orientation, winding number 1); then its union area goes to area[0]."""
    n = p.shape[0]
    pos = neg = ups = downs = 0
    tri = 0.0
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        c = p[i, 0] * p[j, 1] - p[i, 1] * p[j, 0]
        tri += c
        pos += c > 0.0
        neg += c < 0.0
        # an edge turning one way crosses the line y = 0 only on the ray x > 0 when it
        # goes up (counter-clockwise) or down (clockwise): those crossings count windings
        ups += (p[i, 1] < 0.0) & (p[j, 1] >= 0.0)
        downs += (p[i, 1] >= 0.0) & (p[j, 1] < 0.0)
    if pos == n and ups == 1:
        area[0] = 0.5 * tri
        return True
    if neg == n and downs == 1:
        area[0] = -0.5 * tri
        return True
    return False


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _breakpoint_union(p, sc):
    """The union area of any fan p (n, 2) about the origin: the NumPy reference's
    construction, with the breakpoints of the edges that cross each other (the reference
    takes every two edges' lines: a superset, the same area; ``sc``: :func:`_scratch`)."""
    n = p.shape[0]
    ang, cs, sn = sc[0], sc[1], sc[2]
    # each edge's ends, direction and cross products, once for all breakpoints
    px, py, qx, qy, ex, ey, t2, num = sc[3], sc[4], sc[5], sc[6], sc[7], sc[8], sc[9], sc[10]
    for i in range(n):
        ip = i + 1 if i + 1 < n else 0
        px[i], py[i], qx[i], qy[i] = p[i, 0], p[i, 1], p[ip, 0], p[ip, 1]
        ex[i], ey[i] = qx[i] - px[i], qy[i] - py[i]
        t2[i] = px[i] * qy[i] - py[i] * qx[i]
        num[i] = px[i] * ey[i] - py[i] * ex[i]
    m = 0
    for i in range(n):
        ang[m] = math.atan2(p[i, 1], p[i, 0])
        m += 1
    for i in range(n):
        for j in range(i + 1, n):
            den = ex[i] * ey[j] - ey[i] * ex[j]
            s = ((px[j] - px[i]) * ey[j] - (py[j] - py[i]) * ex[j]) / den
            t = ((px[j] - px[i]) * ey[i] - (py[j] - py[i]) * ex[i]) / den
            # only where the two edges themselves cross can the farthest edge change
            # (elsewhere a line crossing only splits an interval): a NaN fails both tests
            if -CROSS_SLACK <= s <= 1.0 + CROSS_SLACK and -CROSS_SLACK <= t <= 1.0 + CROSS_SLACK:
                ang[m] = math.atan2(py[i] + s * ey[i], px[i] + s * ex[i])
                m += 1
    srt = ang[:m]
    srt.sort()
    for k in range(m):  # each breakpoint's direction, once
        cs[k], sn[k] = math.cos(srt[k]), math.sin(srt[k])
    union = 0.0
    for k in range(m):
        k1 = k + 1 if k + 1 < m else 0
        a0, c0, s0, c1, s1 = srt[k], cs[k], sn[k], cs[k1], sn[k1]
        a1 = srt[k1] if k + 1 < m else srt[0] + 2 * np.pi
        if a1 - a0 < 3.0:  # the bisector, unnormalised (only signs and ratios of r matter)
            dx, dy = c0 + c1, s0 + s1
        else:  # near or past a half turn the sum of the two directions is no bisector
            mid = 0.5 * (a0 + a1)
            dx, dy = math.cos(mid), math.sin(mid)
        best, r_best = -1, 0.0
        for i in range(n):
            inside = ((px[i] * dy - py[i] * dx) * t2[i] > 0) & (
                (dx * qy[i] - dy * qx[i]) * t2[i] > 0
            )
            r = num[i] / (dx * ey[i] - dy * ex[i]) if inside else 0.0
            if best < 0 or r > r_best or (math.isnan(r) and not math.isnan(r_best)):
                best, r_best = i, r  # np.argmax: the first maximum, a NaN counting as one
        if not r_best > 0:
            continue
        r0 = num[best] / (c0 * ey[best] - s0 * ex[best])
        r1 = num[best] / (c1 * ey[best] - s1 * ex[best])
        piece = 0.5 * r0 * r1 * math.sin(a1 - a0)
        if math.isfinite(piece):
            union += piece
    return union


@nb.njit(cache=True, nogil=True)
def _scratch(n):
    """The breakpoint construction's scratch for fans of n particles: n + n (n - 1) / 2
    angles and their directions, and 8 rows of per-edge values."""
    return np.empty((11, max(n + n * (n - 1) // 2, n)))


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _fan_area(p, sc, area):
    """(union, overlap) of the fan p (n, 2) about the origin (``sc``, ``area``: scratch)."""
    if _tiled(p, area):
        return area[0], 0.0
    n = p.shape[0]
    tri = 0.0
    for i in range(n):
        ip = i + 1 if i + 1 < n else 0
        tri += abs(p[i, 0] * p[ip, 1] - p[i, 1] * p[ip, 0])
    union = _breakpoint_union(p, sc)
    return union, max(0.5 * tri - union, 0.0)


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _fan_areas(ring, apex, union, overlap):
    """(union, overlap) of every fan k of ``ring`` (N, n, 2) about ``apex`` (N, 2)."""
    n = ring.shape[1]
    p = np.empty((n, 2))
    sc = _scratch(n)
    area = np.empty(1)
    for k in range(ring.shape[0]):
        for i in range(n):
            p[i, 0] = ring[k, i, 0] - apex[k, 0]
            p[i, 1] = ring[k, i, 1] - apex[k, 1]
        union[k], overlap[k] = _fan_area(p, sc, area)


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _projected_unions(pos, rows, b, contact, union):
    """The union area of fan ``rows[q]`` of world positions ``pos`` (N, n, 3) projected with
    ``b`` (3, 2) into ``union[q]``, about the projected ``contact`` (N, 3), or the ring's
    centroid when ``contact`` has no rows: plane_fan and fan_union_area in one pass, no
    arrays between (nor a copy of the frames measured)."""
    n = pos.shape[1]
    ring = np.empty((n, 2))
    p = np.empty((n, 2))
    sc = _scratch(n)
    area = np.empty(1)
    for q in range(rows.shape[0]):
        k = rows[q]
        cx = cy = 0.0
        for i in range(n):
            for j in range(2):
                ring[i, j] = (
                    pos[k, i, 0] * b[0, j] + pos[k, i, 1] * b[1, j] + pos[k, i, 2] * b[2, j]
                )
            cx += ring[i, 0]
            cy += ring[i, 1]
        if contact.shape[0] > 0:
            cx = contact[k, 0] * b[0, 0] + contact[k, 1] * b[1, 0] + contact[k, 2] * b[2, 0]
            cy = contact[k, 0] * b[0, 1] + contact[k, 1] * b[1, 1] + contact[k, 2] * b[2, 1]
        else:
            cx, cy = cx / n, cy / n
        for i in range(n):
            p[i, 0] = ring[i, 0] - cx
            p[i, 1] = ring[i, 1] - cy
        union[q] = _fan_area(p, sc, area)[0]


def fan_union_area(ring_xy: np.ndarray, apex_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(union area, overlap area) of the triangles (apex, ring i, ring i + 1);
    ``ring_xy`` (..., n, 2), ``apex_xy`` (..., 2), any units (areas in their square)."""
    ring = np.asarray(ring_xy, dtype=float)
    shape = ring.shape[:-2]
    apex = np.broadcast_to(np.asarray(apex_xy, dtype=float), (*shape, 2))
    flat_ring = np.ascontiguousarray(ring.reshape(-1, *ring.shape[-2:]))
    union = np.empty(flat_ring.shape[0])
    overlap = np.empty_like(union)
    _fan_areas(flat_ring, np.ascontiguousarray(apex.reshape(-1, 2)), union, overlap)
    return union.reshape(shape), overlap.reshape(shape)


def fan_union_area_numpy(ring_xy: np.ndarray, apex_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
    pos = np.asarray(positions_m, dtype=float)
    shape = pos.shape[:-2]
    flat = np.ascontiguousarray(pos.reshape(-1, *pos.shape[-2:]))
    if contact_m is None:
        contact = np.zeros((0, 3))
    else:
        contact = np.broadcast_to(np.asarray(contact_m, dtype=float), (*shape, 3))
        contact = np.ascontiguousarray(contact.reshape(-1, 3))
    rows = np.arange(flat.shape[0])
    return _unions(flat, rows, basis, contact).reshape(shape) / unfolded_area_m2


def unfolding_at(
    positions_m: np.ndarray, frames: np.ndarray, basis: np.ndarray, unfolded_area_m2: float
) -> np.ndarray:
    """:func:`particle_unfolding` (apex at the centroid) of frames ``frames`` of every
    rollout's positions (B, F, 8, 3), shape (B, len(frames)), read in place: no copy of the
    selected frames (a batch records its Poincaré samples between them)."""
    pos = np.ascontiguousarray(positions_m, dtype=float)
    b_n, f_n = pos.shape[:2]
    frames = np.asarray(frames, np.int64)
    rows = (np.arange(b_n)[:, None] * f_n + frames[None, :]).ravel()
    union = _unions(pos.reshape(-1, *pos.shape[-2:]), rows, basis, np.zeros((0, 3)))
    return union.reshape(b_n, frames.size) / unfolded_area_m2


def _unions(flat: np.ndarray, rows: np.ndarray, basis: np.ndarray, contact: np.ndarray):
    union = np.empty(rows.size)
    b = np.ascontiguousarray(np.asarray(basis, dtype=float)[:2].T)
    _projected_unions(flat, rows, b, contact, union)
    return union
