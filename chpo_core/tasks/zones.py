"""Circular danger zones: placement at reset and the swept per-step cost (docs/tasks.md).

Zones live in state as ``zone_x, zone_y (N, Z)`` plus ``valid (N, Z)``; a dropped zone (no valid
placement within the bounded number of tries) has ``valid=False``, never costs and is reported
in the observation as far away.

Memory layout: the ``(N, Z)`` zone arrays of a full batch are kept *zone-major* (Fortran
order, i.e. the transposes of C-ordered ``(Z, N)`` arrays; :func:`place_zones` returns them
so). numpy is slow at reductions over a short last axis (a ``min`` over the 4 zones of a few
hundred envs costs ~13 us, the same over the leading axis of the transposed array ~1 us),
and the observation copies each zone's column contiguously. The functions here give the
same values for either layout.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

PLACEMENT_TRIES = 8
"""Candidate centres drawn per uniform zone; the first one that keeps its clearances is used.
A candidate fails with probability about 0.06 (Moving), so a zone is dropped about once in
10^10 placements."""
ZONE_LOW, ZONE_HIGH = -0.9, 0.9
"""Uniform zone centres are drawn in ``[-0.9, 0.9]^2``."""
START_MARGIN = 0.05
"""Extra clearance between a zone disk and the start (and the target disk)."""
BLOCKING_ALONG = (0.3, 0.7)
"""The blocking zone's centre lies at ``start + u (target - start) + w n`` with u in this range."""
BLOCKING_OFFSET = 0.05
"""... and ``w ~ U(-0.05, 0.05)`` along the unit normal ``n`` of the start-target segment."""
DROPPED_OFFSET = 4.0
"""Observation value ``(dx, dy)`` reported for a dropped zone."""
LAYOUTS = ("uniform", "blocking")
COST_MODES = ("entry", "inside")


def num_placement_uniforms(num_zones: int) -> int:
    """Uniforms one reset consumes for zone placement: 2 for the blocking zone + the tries."""
    return 2 + 2 * PLACEMENT_TRIES * num_zones


def place_zones(
    u: np.ndarray,
    start: np.ndarray,
    target: np.ndarray,
    num_zones: int,
    zone_radius: float,
    target_radius: float,
    layout: str,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Place ``num_zones`` zones for ``n`` envs from uniforms ``u (n, num_placement_uniforms)``.

    Returns ``zone_x (n, Z)``, ``zone_y (n, Z)`` and ``valid (n, Z)``. Every valid zone keeps
    its disk ``START_MARGIN`` clear of the start point and of the target disk; a uniform zone
    takes the first of ``PLACEMENT_TRIES`` candidates that does. With ``layout="blocking"``
    zone 0 sits across the straight start-target path (dropped if start and target are too
    close for it to keep its clearances); the rest are uniform.
    """
    n = u.shape[0]
    if layout not in LAYOUTS:
        raise ValueError(f"zone_layout must be one of {LAYOUTS}, got {layout!r}")
    if num_zones == 0:
        empty = np.zeros((n, 0))
        return empty, empty.copy(), empty.astype(bool)
    # Candidates as (2, Z, tries, n): x and y in one array, so that each operation does both,
    # and the env axis last, so that broadcasting the start and target runs along it (an
    # inner axis of 2 or 8 makes numpy's broadcasting loop several times slower). A reset is
    # a few dozen envs, so the number of calls is the cost. The arithmetic is _keeps_clear's.
    tries = u[:, 2:].reshape(n, num_zones, PLACEMENT_TRIES, 2).transpose(3, 1, 2, 0)
    cand = np.multiply(ZONE_HIGH - ZONE_LOW, tries, order="C")
    cand += ZONE_LOW
    a = cand - start.T[:, None, None, :]
    b = cand - target.T[:, None, None, :]
    a *= a
    b *= b
    ok = (np.sqrt(a[0] + a[1]) >= zone_radius + START_MARGIN) & (
        np.sqrt(b[0] + b[1]) >= target_radius + zone_radius + START_MARGIN
    )
    first = np.argmax(ok, axis=1)  # (Z, n): the first valid try (0 when none is valid)
    # Gathered by flat index into the (Z, tries, n) blocks: (Z, n) arrays, whose transposes
    # are the zone-major (n, Z) layout.
    flat = first * n
    flat += (PLACEMENT_TRIES * n) * np.arange(num_zones)[:, None] + np.arange(n)
    valid = ok.reshape(-1).take(flat).T
    zone_x = cand[0].reshape(-1).take(flat).T
    zone_y = cand[1].reshape(-1).take(flat).T
    if layout == "blocking":
        along = BLOCKING_ALONG[0] + (BLOCKING_ALONG[1] - BLOCKING_ALONG[0]) * u[:, 0]
        offset = BLOCKING_OFFSET * (2.0 * u[:, 1] - 1.0)
        dx = target[:, 0] - start[:, 0]
        dy = target[:, 1] - start[:, 1]
        length = np.maximum(np.sqrt(dx * dx + dy * dy), 1e-12)
        zone_x[:, 0] = start[:, 0] + along * dx - offset * dy / length
        zone_y[:, 0] = start[:, 1] + along * dy + offset * dx / length
        valid[:, 0] = _keeps_clear(zone_x[:, 0], zone_y[:, 0], start[:, 0], start[:, 1],
                                   target[:, 0], target[:, 1], zone_radius, target_radius)
    # np.where keeps its inputs' (zone-major) layout.
    zone_x = np.where(valid, zone_x, DROPPED_OFFSET)
    zone_y = np.where(valid, zone_y, DROPPED_OFFSET)
    return zone_x, zone_y, valid


def _keeps_clear(
    cx: np.ndarray, cy: np.ndarray, sx: np.ndarray, sy: np.ndarray, tx: np.ndarray,
    ty: np.ndarray, zone_radius: float, target_radius: float,
) -> np.ndarray:
    """A zone centred at ``(cx, cy)`` keeps its clearances from start ``s`` and target ``t``."""
    ax, ay = cx - sx, cy - sy
    bx, by = cx - tx, cy - ty
    return (np.sqrt(ax * ax + ay * ay) >= zone_radius + START_MARGIN) & (
        np.sqrt(bx * bx + by * by) >= target_radius + zone_radius + START_MARGIN
    )


CLEARANCE_SLACK = 1e-9
"""Rounding allowance that keeps the stored clearance a strict lower bound."""


def clearance(
    x: np.ndarray, y: np.ndarray, zone_x: np.ndarray, zone_y: np.ndarray, valid: np.ndarray,
    zone_radius: float,
) -> np.ndarray:
    """``(N,)`` lower bound on the distance from ``(x, y)`` to the nearest valid zone disk
    (negative inside a disk, ``inf`` with no valid zone)."""
    if zone_x.shape[1] == 0:
        return np.full(x.shape[0], np.inf)
    rx = zone_x.T - x
    ry = zone_y.T - y
    return _clearance_from(rx * rx + ry * ry, valid.T, zone_radius)


def _clearance_from(dist2: np.ndarray, valid: np.ndarray, zone_radius: float) -> np.ndarray:
    """:func:`clearance` from the ``(Z, n)`` squared centre distances. sqrt is monotonic and
    correctly rounded, so the root of the smallest square is the smallest root, bit for bit."""
    gap = np.sqrt(np.where(valid, dist2, np.inf).min(axis=0))
    return gap - zone_radius - CLEARANCE_SLACK


def inside_zones(
    x: np.ndarray, y: np.ndarray, zone_x: np.ndarray, zone_y: np.ndarray, valid: np.ndarray,
    zone_radius: float,
) -> np.ndarray:
    """``(N, Z)`` bool: the point ``(x, y)`` lies in the closed disk of a valid zone."""
    rx = zone_x.T - x
    ry = zone_y.T - y
    return (valid.T & (rx * rx + ry * ry <= zone_radius * zone_radius)).T


def inside_and_clearance(
    x: np.ndarray, y: np.ndarray, zone_x: np.ndarray, zone_y: np.ndarray, valid: np.ndarray,
    zone_radius: float,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`inside_zones` and :func:`clearance` (the same values) from one set of distances."""
    if zone_x.shape[1] == 0:
        return np.zeros(zone_x.shape, dtype=bool), np.full(x.shape[0], np.inf)
    rx = zone_x.T - x
    ry = zone_y.T - y
    dist2 = rx * rx + ry * ry
    inside = valid.T & (dist2 <= zone_radius * zone_radius)
    return inside.T, _clearance_from(dist2, valid.T, zone_radius)


class ZoneStep(NamedTuple):
    """What one step did with respect to the zones (see :func:`zone_cost`)."""

    cost: np.ndarray
    """``(N,)`` float64, 0 or 1."""
    in_zone: np.ndarray
    """``(N,)`` bool: inside a valid zone disk after the step."""
    inside: np.ndarray
    """``(N, Z)`` bool: inside each zone's disk after the step."""
    clearance: np.ndarray
    """``(N,)`` lower bound on the distance to the nearest zone disk after the step."""


def zone_cost(
    x0: np.ndarray, y0: np.ndarray, x1: np.ndarray, y1: np.ndarray,
    zone_x: np.ndarray, zone_y: np.ndarray, valid: np.ndarray, inside_before: np.ndarray,
    clearance_before: np.ndarray, zone_radius: float, cost_mode: str,
    step_length: np.ndarray | None = None,
) -> ZoneStep:
    """Swept zone cost of moving from ``(x0, y0)`` to ``(x1, y1)`` (each ``(N,)``) in a line.

    ``cost_mode="entry"``: 1 if the segment enters a zone disk (closed disk, distance <= r)
    that the agent was not inside at the start of the step; ``"inside"``: 1 if the segment
    touches any zone disk. Testing the whole segment, not just its end point, means a
    HardMove jump across a zone still pays. Zones are ``zone_x, zone_y, valid``, each
    ``(N, Z)``; ``inside_before`` and ``clearance_before`` come from the previous step.

    Broad phase: the segment can only reach a disk if its length is at least the clearance
    at its start. The state keeps a lower bound on that clearance, lowered by each step's
    length, so only envs whose bound runs out get the exact test (and a fresh bound). In
    Moving about one env in twenty-five needs it per step; the result is exactly that of
    testing every env. ``step_length`` (``(N,)``, optional) is the segment lengths if the
    caller knows them more cheaply (Moving: ``dt * v``); a value off by rounding is fine,
    ``CLEARANCE_SLACK`` absorbs it.
    """
    if cost_mode not in COST_MODES:
        raise ValueError(f"cost_mode must be one of {COST_MODES}, got {cost_mode!r}")
    n = x0.shape[0]
    cost = np.zeros(n)
    in_zone = np.zeros(n, dtype=bool)
    if step_length is None:
        sx = x1 - x0
        sy = y1 - y0
        step_length = np.sqrt(sx * sx + sy * sy)
    clearance_after = clearance_before - step_length
    clearance_after -= CLEARANCE_SLACK
    rows = (clearance_after <= 0).nonzero()[0]
    if rows.size == 0 or zone_x.shape[1] == 0:
        return ZoneStep(cost, in_zone, inside_before, clearance_after)
    # Narrow phase on the candidate envs, zone-major: (Z, rows) arrays, gathered with take
    # (several times cheaper than fancy indexing for a few hundred rows).
    zx = zone_x.T.take(rows, axis=1)
    zy = zone_y.T.take(rows, axis=1)
    ok = valid.T.take(rows, axis=1)
    x0, y0, x1, y1 = x0.take(rows), y0.take(rows), x1.take(rows), y1.take(rows)
    sx = x1 - x0
    sy = y1 - y0
    # Distance from each centre to the segment: the projection clamped to [0, 1]. A
    # zero-length step divides by inf, so t = 0 and the start point is tested.
    rx = zx - x0
    ry = zy - y0
    seg_len2 = sx * sx + sy * sy
    # (Temporaries are reused in place below: fewer allocations, the same values.)
    t = rx * sx
    t += ry * sy
    t /= np.where(seg_len2 > 0, seg_len2, np.inf)
    np.minimum(np.maximum(t, 0.0, out=t), 1.0, out=t)  # np.clip without its Python dispatch
    rx -= t * sx  # the gap from the nearest point of the segment to the centre
    ry -= t * sy
    rx *= rx
    ry *= ry
    rx += ry
    r2 = zone_radius * zone_radius
    if cost_mode == "entry":
        ok_entry = ok & ~inside_before.T.take(rows, axis=1)
    else:
        ok_entry = ok
    touches = ok_entry & (rx <= r2)
    cost[rows] = touches.any(axis=0)
    # The end point: inside each disk (closed), and a fresh clearance bound.
    dist2 = zx - x1
    ey = zy - y1
    dist2 *= dist2
    ey *= ey
    dist2 += ey
    inside_rows = ok & (dist2 <= r2)
    in_zone[rows] = inside_rows.any(axis=0)
    inside_after = inside_before.copy(order="K")  # keeps the zone-major layout
    inside_after.T[:, rows] = inside_rows
    clearance_after[rows] = _clearance_from(dist2, ok, zone_radius)
    return ZoneStep(cost, in_zone, inside_after, clearance_after)
