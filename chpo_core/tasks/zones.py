"""Circular danger zones: placement at reset and the swept per-step cost (TASKS.md).

Zones live in state as ``zone_x, zone_y (N, Z)`` plus ``valid (N, Z)``; a dropped zone (no valid
placement within the bounded number of tries) has ``valid=False``, never costs and is reported
in the observation as far away.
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
    tries = u[:, 2:].reshape(n, num_zones, PLACEMENT_TRIES, 2)
    cand_x = ZONE_LOW + (ZONE_HIGH - ZONE_LOW) * tries[..., 0]
    cand_y = ZONE_LOW + (ZONE_HIGH - ZONE_LOW) * tries[..., 1]
    ok = _keeps_clear(cand_x, cand_y, start[:, 0, None, None], start[:, 1, None, None],
                      target[:, 0, None, None], target[:, 1, None, None], zone_radius,
                      target_radius)
    first = np.argmax(ok, axis=2)  # index of the first valid try (0 when none is valid)
    env = np.arange(n)[:, None]
    zone = np.arange(num_zones)[None, :]
    zone_x, zone_y, valid = cand_x[env, zone, first], cand_y[env, zone, first], ok[env, zone, first]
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
    rx = zone_x - x[:, None]
    ry = zone_y - y[:, None]
    gap = np.where(valid, np.sqrt(rx * rx + ry * ry), np.inf).min(axis=1)
    return gap - zone_radius - CLEARANCE_SLACK


def inside_zones(
    x: np.ndarray, y: np.ndarray, zone_x: np.ndarray, zone_y: np.ndarray, valid: np.ndarray,
    zone_radius: float,
) -> np.ndarray:
    """``(N, Z)`` bool: the point ``(x, y)`` lies in the closed disk of a valid zone."""
    rx = zone_x - x[:, None]
    ry = zone_y - y[:, None]
    return valid & (rx * rx + ry * ry <= zone_radius * zone_radius)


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
    testing every env.
    """
    if cost_mode not in COST_MODES:
        raise ValueError(f"cost_mode must be one of {COST_MODES}, got {cost_mode!r}")
    n = x0.shape[0]
    cost = np.zeros(n)
    in_zone = np.zeros(n, dtype=bool)
    sx = x1 - x0
    sy = y1 - y0
    clearance_after = clearance_before - np.sqrt(sx * sx + sy * sy) - CLEARANCE_SLACK
    rows = np.flatnonzero(clearance_after <= 0)
    if rows.size == 0 or zone_x.shape[1] == 0:
        return ZoneStep(cost, in_zone, inside_before, clearance_after)
    # Narrow phase on the candidate envs: distance from each centre to the segment
    # (projection clamped to [0, 1]; a zero-length step tests the start point).
    zx, zy, ok = zone_x[rows], zone_y[rows], valid[rows]
    rx = zx - x0[rows, None]
    ry = zy - y0[rows, None]
    sx, sy = sx[rows, None], sy[rows, None]
    seg_len2 = sx * sx + sy * sy
    proj = rx * sx + ry * sy
    seg_len2 = np.broadcast_to(seg_len2, proj.shape)
    t = np.clip(np.divide(proj, seg_len2, out=np.zeros_like(proj), where=seg_len2 > 0), 0.0, 1.0)
    gap_x = rx - t * sx
    gap_y = ry - t * sy
    r2 = zone_radius * zone_radius
    touches = ok & (gap_x * gap_x + gap_y * gap_y <= r2)
    if cost_mode == "entry":
        touches &= ~inside_before[rows]
    cost[rows] = touches.any(axis=1)
    inside_rows = inside_zones(x1[rows], y1[rows], zx, zy, ok, zone_radius)
    in_zone[rows] = inside_rows.any(axis=1)
    inside_after = inside_before.copy()
    inside_after[rows] = inside_rows
    clearance_after[rows] = clearance(x1[rows], y1[rows], zx, zy, ok, zone_radius)
    return ZoneStep(cost, in_zone, inside_after, clearance_after)
