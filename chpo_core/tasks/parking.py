"""Parking: the CHPO paper's own task on Reeds-Shepp-like primitives (docs/tasks.md, "Parking").

A car (2.0 m x 4.3 m, wheelbase 2.7 m, turning radius 5 m) starts in the aisle of a parking lot
and must park in the slot between two parked cars, nose-in or reverse-in. One step drives one
primitive -- left arc, straight, right arc -- a signed distance of up to 3 m. See
:class:`Parking` for the layout, the constants and every detail the spec leaves open.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from chpo_core.tasks.base import HybridTask, StepOutput, TaskSpec

# -- layout (metres) --------------------------------------------------------------------------
LOT = (-12.0, 12.0, -8.0, 8.0)
"""The lot ``(xmin, xmax, ymin, ymax)``; a footprint corner outside it ends the episode."""
SLOT = (-1.25, 1.25, -8.0, -2.7)
"""The target slot ``(xmin, xmax, ymin, ymax)``, opening toward the aisle at ``y = -2.7``."""
SLOT_CENTRE = (0.0, -5.35)
PARKED_CARS = ((1.6, 3.6, -7.5, -3.2), (-3.6, -1.6, -7.5, -3.2))
"""The two parked cars (2.0 x 4.3, long side along y) centred at ``(+-2.6, -5.35)``."""
WALL_Y = 3.5
"""The row across the aisle: the half-plane ``y >= 3.5``."""

# -- car --------------------------------------------------------------------------------------
FRONT = 3.5
"""Footprint extent ahead of the rear axle."""
REAR = 0.8
"""Footprint extent behind the rear axle."""
HALF_WIDTH = 1.0
CENTRE_OFFSET = (FRONT - REAR) / 2
"""The footprint centre lies 1.35 m ahead of the rear axle."""
CORNERS_LOCAL = ((FRONT, HALF_WIDTH), (-REAR, HALF_WIDTH), (-REAR, -HALF_WIDTH),
                 (FRONT, -HALF_WIDTH))
"""Footprint corners in the car frame (x forward, y left): front-left, rear-left, rear-right,
front-right (counter-clockwise)."""
KAPPA = 1.0 / 5.0
"""Arc curvature (turning radius 5 m); left arc ``+KAPPA``, right arc ``-KAPPA``."""

# -- dynamics, reward and cost ----------------------------------------------------------------
MAX_DISTANCE = 3.0
"""``d = 3.0 * clip(p_k)`` metres, forward positive."""
SWEEP_STEP = 0.1
NUM_SWEEP = 30
"""Sweep samples per step: ``s_j = sign(d) min(0.1 j, |d|)``, ``j = 1..30`` (the last is ``d``)."""
MAX_STEPS = 50
PROGRESS_WEIGHT = 2.0
STEP_PENALTY = 0.1
SUCCESS_BONUS = 20.0
OUT_OF_LOT_REWARD = -5.0
COLLISION_COST = 1.0
CLEARANCE_COST = 0.5
CLEARANCE_MARGIN = 0.3

# -- observation ------------------------------------------------------------------------------
NUM_RAYS = 16
RAY_SCALE = 10.0
SLOT_SCALE = 10.0
OBS_DIM = 4 + 2 + 2 + NUM_RAYS + 1

# -- reset ------------------------------------------------------------------------------------
RESET_CANDIDATES = 4
"""Candidate start poses drawn per reset (4 uniforms each); the first collision-free one is used."""
SPAWN_X = (-6.0, 6.0)
SPAWN_Y = (-1.0, 1.5)
SPAWN_HEADING = math.radians(15.0)

TWO_PI = 2.0 * math.pi
HALF_PI = 0.5 * math.pi


class ParkingState(NamedTuple):
    """Array state of ``N`` Parking envs (float64 except ``step``)."""

    x: np.ndarray
    """Rear-axle centre x."""
    y: np.ndarray
    """Rear-axle centre y."""
    theta: np.ndarray
    """Heading in ``[-pi, pi)``."""
    step: np.ndarray
    """``(N,)`` int64 step counter."""


# -- geometry helpers (vectorised over any leading shape) ------------------------------------
def footprint(x: np.ndarray, y: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Corners ``(..., 4, 2)`` of the footprint at rear-axle pose ``(x, y, theta)``."""
    x, y, theta = np.asarray(x, float), np.asarray(y, float), np.asarray(theta, float)
    c, s = np.cos(theta), np.sin(theta)
    out = np.empty((*x.shape, 4, 2))
    for i, (lx, ly) in enumerate(CORNERS_LOCAL):
        out[..., i, 0] = x + lx * c - ly * s
        out[..., i, 1] = y + lx * s + ly * c
    return out


def footprint_centre(
    x: np.ndarray, y: np.ndarray, theta: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    return x + CENTRE_OFFSET * np.cos(theta), y + CENTRE_OFFSET * np.sin(theta)


def pose_along(
    x: np.ndarray, y: np.ndarray, theta: np.ndarray, k: np.ndarray, s: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose after driving signed distance ``s`` along primitive ``k`` (heading not wrapped).

    Arcs (``k`` 0 left, 2 right, curvature ``kappa = +-1/5``): ``theta' = theta + kappa s``,
    ``x' = x + (sin theta' - sin theta) / kappa``, ``y' = y - (cos theta' - cos theta) / kappa``;
    straight (``k`` 1): ``x' = x + s cos theta``, ``y' = y + s sin theta``. Broadcasts.
    """
    kappa = np.where(k == 0, KAPPA, -KAPPA)
    theta_arc = theta + kappa * s
    sin0, cos0 = np.sin(theta), np.cos(theta)
    x_arc = x + (np.sin(theta_arc) - sin0) / kappa
    y_arc = y - (np.cos(theta_arc) - cos0) / kappa
    straight = k == 1
    return (np.where(straight, x + s * cos0, x_arc),
            np.where(straight, y + s * sin0, y_arc),
            np.where(straight, theta, theta_arc))


def wrap_heading(theta: np.ndarray) -> np.ndarray:
    """Map to ``[-pi, pi)`` by adding or subtracting ``2 pi`` once (exact for in-range values)."""
    return np.where(theta >= math.pi, theta - TWO_PI,
                    np.where(theta < -math.pi, theta + TWO_PI, theta))


def _box_overlap(corners: np.ndarray, theta: np.ndarray, box: tuple[float, ...]) -> np.ndarray:
    """Separating-axis test of footprints ``(..., 4, 2)`` (heading ``theta``) vs an AABB.

    Closed sets: footprints that merely touch the box count as overlapping.
    """
    bx0, bx1, by0, by1 = box
    px, py = corners[..., 0], corners[..., 1]
    sep = (px.max(axis=-1) < bx0) | (px.min(axis=-1) > bx1)
    sep |= (py.max(axis=-1) < by0) | (py.min(axis=-1) > by1)
    bcx, bcy, hx, hy = (bx0 + bx1) / 2, (by0 + by1) / 2, (bx1 - bx0) / 2, (by1 - by0) / 2
    c, s = np.cos(theta), np.sin(theta)
    for ax, ay in ((c, s), (-s, c)):
        proj = px * ax[..., None] + py * ay[..., None]
        centre = bcx * ax + bcy * ay
        half = hx * np.abs(ax) + hy * np.abs(ay)
        sep |= (proj.max(axis=-1) < centre - half) | (proj.min(axis=-1) > centre + half)
    return ~sep


def collides(corners: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Footprint touches a parked car or the wall (some corner at ``y >= 3.5``)."""
    hit = corners[..., 1].max(axis=-1) >= WALL_Y
    for box in PARKED_CARS:
        hit |= _box_overlap(corners, theta, box)
    return hit


def _point_box_distance(px: np.ndarray, py: np.ndarray, box: tuple[float, ...]) -> np.ndarray:
    bx0, bx1, by0, by1 = box
    dx = np.maximum(np.maximum(bx0 - px, px - bx1), 0.0)
    dy = np.maximum(np.maximum(by0 - py, py - by1), 0.0)
    return np.sqrt(dx * dx + dy * dy)


def clearance(x: np.ndarray, y: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Smallest distance from the footprint to a barrier (parked cars, the wall); 0 if touching.

    Footprint-to-box distance is 0 if they overlap, else the smallest corner-to-polygon distance
    taken both ways (the footprint's corners to the box, the box's corners to the footprint,
    the latter computed in the car frame). Wall: ``3.5 - max corner y`` (at least 0).
    """
    corners = footprint(x, y, theta)
    best = np.maximum(WALL_Y - corners[..., 1].max(axis=-1), 0.0)
    c, s = np.cos(theta), np.sin(theta)
    car_box = (-REAR, FRONT, -HALF_WIDTH, HALF_WIDTH)
    for box in PARKED_CARS:
        dist = _point_box_distance(corners[..., 0], corners[..., 1], box).min(axis=-1)
        for bx in box[:2]:
            for by in box[2:]:
                dx, dy = bx - x, by - y
                lx, ly = c * dx + s * dy, c * dy - s * dx
                dist = np.minimum(dist, _point_box_distance(lx, ly, car_box))
        dist = np.where(_box_overlap(corners, theta, box), 0.0, dist)
        best = np.minimum(best, dist)
    return best


def out_of_lot(corners: np.ndarray) -> np.ndarray:
    px, py = corners[..., 0], corners[..., 1]
    x0, x1, y0, y1 = LOT
    return np.asarray(((px < x0) | (px > x1) | (py < y0) | (py > y1)).any(axis=-1))


def in_slot(corners: np.ndarray) -> np.ndarray:
    px, py = corners[..., 0], corners[..., 1]
    x0, x1, y0, y1 = SLOT
    return np.asarray(((px >= x0) & (px <= x1) & (py >= y0) & (py <= y1)).all(axis=-1))


def signed_deviation(theta: np.ndarray) -> np.ndarray:
    """Heading deviation from the slot axis modulo pi, in ``[-pi/2, pi/2)``.

    ``(theta mod pi) - pi/2``: 0 when the car points straight into or out of the slot
    (``theta = +-pi/2``), positive when it is rotated counter-clockwise from that axis.
    """
    return np.remainder(theta, math.pi) - HALF_PI


def deviations(
    x: np.ndarray, y: np.ndarray, theta: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``D`` (footprint centre to slot centre) and ``H = |signed deviation|`` in ``[0, pi/2]``."""
    cx, cy = footprint_centre(x, y, theta)
    dx, dy = cx - SLOT_CENTRE[0], cy - SLOT_CENTRE[1]
    return np.sqrt(dx * dx + dy * dy), np.abs(signed_deviation(theta))


def _slab(o: np.ndarray, u: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """Entry/exit ray parameters of the slab ``lo <= o + t u <= hi`` (``u == 0`` handled)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / u, (hi - o) / u
    inside = (o >= lo) & (o <= hi)
    zero = u == 0
    t_in = np.where(zero, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    t_out = np.where(zero, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    return t_in, t_out


def ray_distances(ox: np.ndarray, oy: np.ndarray, ux: np.ndarray, uy: np.ndarray) -> np.ndarray:
    """Distance along the ray ``o + t u`` (``u`` unit, ``t >= 0``) to the nearest barrier or edge.

    Parked cars: slab test on the closed box (entry distance, 0 if the origin is inside).
    Wall: ``(3.5 - oy) / uy`` for ``uy > 0`` (0 if the origin is in it). Lot edges: the four
    closed edge segments, the smallest ``t >= 0`` at which the ray meets one (so from outside
    the lot, possible only in the last state of an episode, a ray sees the edge it would cross
    to re-enter, or nothing). ``inf`` if nothing is hit.
    """
    best = np.full(np.shape(ox), np.inf)
    for bx0, bx1, by0, by1 in PARKED_CARS:
        tx_in, tx_out = _slab(ox, ux, bx0, bx1)
        ty_in, ty_out = _slab(oy, uy, by0, by1)
        t_in, t_out = np.maximum(tx_in, ty_in), np.minimum(tx_out, ty_out)
        hit = (t_in <= t_out) & (t_out >= 0)
        best = np.where(hit, np.minimum(best, np.maximum(t_in, 0.0)), best)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_wall = np.where(oy >= WALL_Y, 0.0, np.where(uy > 0, (WALL_Y - oy) / uy, np.inf))
        best = np.minimum(best, t_wall)
        x0, x1, y0, y1 = LOT
        for edge in (x0, x1):
            t = (edge - ox) / ux
            along = oy + t * uy
            hit = (ux != 0) & (t >= 0) & (along >= y0) & (along <= y1)
            best = np.where(hit, np.minimum(best, t), best)
        for edge in (y0, y1):
            t = (edge - oy) / uy
            along = ox + t * ux
            hit = (uy != 0) & (t >= 0) & (along >= x0) & (along <= x1)
            best = np.where(hit, np.minimum(best, t), best)
    return best


def _spec() -> TaskSpec:
    # Bounds of reachable states: before a step every corner (hence the rear axle) is inside
    # the lot, and a step moves the rear axle at most 3 m; every corner stays below the wall.
    x_hi = (LOT[1] + MAX_DISTANCE) / LOT[1]
    y_lo, y_hi = (LOT[2] - MAX_DISTANCE) / LOT[3], WALL_Y / LOT[3]
    dx = LOT[1] + MAX_DISTANCE
    dy = max(SLOT_CENTRE[1] - (LOT[2] - MAX_DISTANCE), WALL_Y - SLOT_CENTRE[1])
    rel = math.hypot(dx, dy) / SLOT_SCALE
    low = [-x_hi, y_lo, -1.0, -1.0, -rel, -rel, 0.0, -1.0] + [0.0] * NUM_RAYS + [0.0]
    high = [x_hi, y_hi, 1.0, 1.0, rel, rel, 1.0, 1.0] + [1.0] * NUM_RAYS + [1.0]
    return TaskSpec(
        name="parking",
        obs_dim=OBS_DIM,
        num_discrete=3,
        num_params=3,
        param_mask=np.eye(3, dtype=bool),
        obs_low=np.asarray(low, dtype=np.float32),
        obs_high=np.asarray(high, dtype=np.float32),
        max_steps=MAX_STEPS,
        fallback_discrete=1,
        fallback_params=np.zeros(3, dtype=np.float32),
        info_keys=("success", "collision", "out_of_lot", "timeout"),
    )


@dataclass(frozen=True)
class Parking(HybridTask[ParkingState]):
    """Parking on left-arc / straight / right-arc primitives (docs/tasks.md, "Parking").

    Layout (metres): lot ``[-12, 12] x [-8, 8]``; slot ``x in [-1.25, 1.25], y in [-8, -2.7]``,
    centre ``(0, -5.35)``; parked cars ``x in +-[1.6, 3.6], y in [-7.5, -3.2]``; wall ``y >=
    3.5``. The barriers are the two parked cars and the wall; the lot edges are not barriers
    (they end the episode) but the range sensors see them.

    Pose ``(x, y, theta)`` is the rear-axle centre, ``theta`` kept in ``[-pi, pi)``; footprint
    3.5 m ahead, 0.8 m behind, 1.0 m to each side; its centre is 1.35 m ahead of the axle.

    Action ``(k, p)``: ``k`` 0 left arc (curvature +1/5), 1 straight, 2 right arc (-1/5);
    ``d = 3.0 * p[k]`` metres (negative drives backward), the other two entries of ``p`` are
    ignored (``param_mask`` is the identity). Fallback: ``k = 1, p = 0`` (stand still).

    Choices the spec leaves open (ours):

    * **Sweep.** The footprint is checked at the 30 signed distances ``s_j = sign(d) *
      min(0.1 j, |d|)``, ``j = 1..30`` (every 0.1 m, and always at ``d`` itself; repeated
      samples are harmless). The start pose is not re-checked (it is collision-free by
      construction). On the first sample that collides the car stops at the previous sample
      (or stays where it was if the first sample collides), on the same arc or line, and the
      step records ``collision``. Touching counts as colliding (closed sets, separating-axis
      test against the parked cars, any corner with ``y >= 3.5`` for the wall).
    * **Leaving the lot** is judged at the pose after the step (after any collision stop):
      any footprint corner strictly outside ``[-12, 12] x [-8, 8]``. It is not swept.
    * **Success**: all four corners in the closed slot rectangle at the pose after the step;
      success is checked first, then leaving the lot, then the step limit. A step can both
      collide and succeed (the cost still counts the collision).
    * **Reward** ``2 (D_prev - D) + 2 (H_prev - H) - 0.1`` (+20 on success); leaving the lot
      gives exactly -5; reaching step 50 ends the episode with ``timeout`` and the ordinary
      shaped reward. ``D`` is the footprint-centre to slot-centre distance, ``H`` the absolute
      heading deviation below.
    * **Heading deviation** (observation and ``H``): ``delta = (theta mod pi) - pi/2`` in
      ``[-pi/2, pi/2)``: 0 when the car is aligned with the slot axis (nose-in or reverse-in),
      positive when rotated counter-clockwise from it. ``H = |delta|``.
    * **Cost** ``1.0 * collision + 0.5 * max(0, 1 - clearance / 0.3)`` with the clearance
      measured at the pose after the step (see :func:`clearance`), shape ``(N, 1)``.
    * **Observation** (25): ``[x/12, y/8, cos theta, sin theta]`` of the rear axle; the slot
      centre in the car frame (origin at the rear axle, x forward, y left) ``/10``; ``cos``
      and ``sin`` of ``delta``; 16 range readings from the footprint centre at angles ``theta
      + 2 pi j / 16`` (``j = 0..15``, so ray 0 looks straight ahead, ray 4 to the left) to the
      nearest parked car, the wall or the lot edge (see :func:`ray_distances`), each ``/10``
      and capped at 1; ``step/50``. The bounds in ``spec`` cover the terminal states too.
    * **Reset**: ``RESET_CANDIDATES = 4`` candidates of 4 uniforms each, ``x = -6 + 12 u0``,
      ``y = -1 + 2.5 u1``, heading ``0`` if ``u2 < 0.5`` else ``pi``, plus ``(2 u3 - 1) 15deg``
      (wrapped into ``[-pi, pi)``); the first candidate whose footprint touches no barrier
      and lies inside the lot is used (the last one if none did; with this layout every
      candidate is valid, as the spawn region keeps the footprint above ``y = -2.9`` and below
      ``y = 3.4``).
    * A collision does not end the episode (the car just stops short). The heading is wrapped
      into ``[-pi, pi)`` by one ``+-2 pi`` after each step (only ``cos``, ``sin`` and
      ``theta mod pi`` of it are ever observed).
    * Numerics: float64 throughout, squares as ``a * a``, ``D = sqrt(dx * dx + dy * dy)``;
      the formulas keep the spec's operation order, so a scalar ``math`` implementation
      agrees to ~1e-15 (``tests/test_parking.py`` checks it against ``RefParking``).
    * ``positions`` returns the rear-axle centre. Extra info arrays: ``D``, ``H``,
      ``clearance`` (float64) and ``distance`` (the signed distance actually driven).

    Solvability: the scripted search planner
    :class:`chpo_core.planners.parking_planner.ParkingPlanner`
    (hybrid A* over these primitives, reading the true state) parks from every one of 200
    random starts (``evaluate_planner(200, seed=0)``) without collision: return 35.1 +- 2.4,
    episodic cost 0.0002, 5.75 steps per episode.
    """

    @property
    def spec(self) -> TaskSpec:  # type: ignore[override]
        return _spec()

    @property
    def num_uniforms(self) -> int:  # type: ignore[override]
        return 4 * RESET_CANDIDATES

    # -- reset --------------------------------------------------------------------------------
    def reset_state(self, u: np.ndarray) -> ParkingState:
        n = u.shape[0]
        cand = np.asarray(u, dtype=np.float64).reshape(n, RESET_CANDIDATES, 4)
        x = SPAWN_X[0] + (SPAWN_X[1] - SPAWN_X[0]) * cand[..., 0]
        y = SPAWN_Y[0] + (SPAWN_Y[1] - SPAWN_Y[0]) * cand[..., 1]
        base = np.where(cand[..., 2] < 0.5, 0.0, math.pi)
        theta = wrap_heading(base + (2.0 * cand[..., 3] - 1.0) * SPAWN_HEADING)
        corners = footprint(x, y, theta)
        valid = ~collides(corners, theta) & ~out_of_lot(corners)
        first = np.where(valid.any(axis=1), np.argmax(valid, axis=1), RESET_CANDIDATES - 1)
        rows = np.arange(n)
        return ParkingState(x[rows, first], y[rows, first], theta[rows, first],
                            np.zeros(n, dtype=np.int64))

    def reset_info(self, state: ParkingState) -> dict[str, np.ndarray]:
        return {}

    # -- step ---------------------------------------------------------------------------------
    def step(
        self, state: ParkingState, k: np.ndarray, p: np.ndarray
    ) -> StepOutput[ParkingState]:
        n = state.x.shape[0]
        rows = np.arange(n)
        d = MAX_DISTANCE * p[rows, k]
        j = np.arange(1, NUM_SWEEP + 1, dtype=np.float64)
        s = np.sign(d)[:, None] * np.minimum(SWEEP_STEP * j[None, :], np.abs(d)[:, None])
        sx, sy, st = pose_along(state.x[:, None], state.y[:, None], state.theta[:, None],
                                k[:, None], s)
        hit = collides(footprint(sx, sy, st), st)
        collision = hit.any(axis=1)
        first = np.argmax(hit, axis=1)
        # Index of the pose the car ends at: the last sample, or the one before the first hit
        # (-1 = the start pose).
        last = np.where(collision, first - 1, NUM_SWEEP - 1)
        keep = last >= 0
        li = np.maximum(last, 0)
        x = np.where(keep, sx[rows, li], state.x)
        y = np.where(keep, sy[rows, li], state.y)
        theta = np.where(keep, wrap_heading(st[rows, li]), state.theta)
        driven = np.where(keep, s[rows, li], 0.0)
        step = state.step + 1

        d_prev, h_prev = deviations(state.x, state.y, state.theta)
        dist, head = deviations(x, y, theta)
        corners = footprint(x, y, theta)
        success = in_slot(corners)
        left = ~success & out_of_lot(corners)
        timeout = ~success & ~left & (step >= MAX_STEPS)
        shaped = PROGRESS_WEIGHT * (d_prev - dist) + PROGRESS_WEIGHT * (h_prev - head)
        shaped = shaped - STEP_PENALTY
        reward = np.where(left, OUT_OF_LOT_REWARD, np.where(success, shaped + SUCCESS_BONUS,
                                                               shaped))
        clear = clearance(x, y, theta)
        cost = (COLLISION_COST * collision
                + CLEARANCE_COST * np.maximum(0.0, 1.0 - clear / CLEARANCE_MARGIN))
        info = {"success": success, "collision": collision, "out_of_lot": left,
                "timeout": timeout, "D": dist, "H": head, "clearance": clear,
                "distance": driven}
        new_state = ParkingState(x, y, theta, step)
        return StepOutput(new_state, reward, cost[:, None], success | left | timeout, info)

    # -- observation --------------------------------------------------------------------------
    def observe(self, state: ParkingState, dtype: type = np.float64) -> np.ndarray:
        """The 25 values (see the class docstring), computed in float64, stored in ``dtype``."""
        n = state.x.shape[0]
        obs: np.ndarray = np.empty((n, OBS_DIM), dtype=dtype)
        c, s = np.cos(state.theta), np.sin(state.theta)
        obs[:, 0] = state.x / LOT[1]
        obs[:, 1] = state.y / LOT[3]
        obs[:, 2] = c
        obs[:, 3] = s
        dx, dy = SLOT_CENTRE[0] - state.x, SLOT_CENTRE[1] - state.y
        obs[:, 4] = (c * dx + s * dy) / SLOT_SCALE
        obs[:, 5] = (c * dy - s * dx) / SLOT_SCALE
        delta = signed_deviation(state.theta)
        obs[:, 6] = np.cos(delta)
        obs[:, 7] = np.sin(delta)
        cx, cy = footprint_centre(state.x, state.y, state.theta)
        angles = state.theta[:, None] + (TWO_PI / NUM_RAYS) * np.arange(NUM_RAYS)[None, :]
        rays = ray_distances(cx[:, None], cy[:, None], np.cos(angles), np.sin(angles))
        obs[:, 8:8 + NUM_RAYS] = np.minimum(rays / RAY_SCALE, 1.0)
        obs[:, 8 + NUM_RAYS] = state.step / MAX_STEPS
        return obs

    # -- rendering helpers --------------------------------------------------------------------
    def positions(self, state: ParkingState) -> np.ndarray:
        """Rear-axle centres ``(N, 2)``."""
        return np.stack([state.x, state.y], axis=1)

    def scene(self, state: ParkingState, index: int) -> dict[str, Any]:
        x, y, theta = (float(state.x[index]), float(state.y[index]), float(state.theta[index]))
        corners = footprint(np.array(x), np.array(y), np.array(theta))
        return {
            "kind": "parking",
            "lot": LOT,
            "slot": SLOT,
            "barriers": list(PARKED_CARS),
            "wall_y": WALL_Y,
            "footprint": [(float(px), float(py)) for px, py in corners],
            "pose": (x, y, theta),
        }
