"""Independent plain-Python reference implementation of the four CPMDP tasks.

Written straight from the task contract (``docs/tasks.md``) and, for the three
gym-hybrid tasks, from the public gym-hybrid / DI-engine sources that file cites.  It does
not import or read anything from ``chpo_core``: tests compare the vectorised core against
this file.

Everything in the step path is scalar float64 Python arithmetic using the ``math`` module
only (no numpy).  It is meant to be readable and obviously correct, not fast.

Module-wide numeric choices (read these before comparing bit-for-bit)
--------------------------------------------------------------------
* ``SQUARE_MODE`` (module global, default ``"pow"``) decides how a square is taken in the
  two places where gym-hybrid squares a number: the agent-target distance ``d`` and the
  Sliding accelerate formula.

  - ``"pow"``: ``v ** 2`` (C ``pow``; this is what gym-hybrid computes, because there
    ``(x1 - x2) ** 2`` is a float64 *scalar* power).  So the target distance is
    ``d = math.sqrt((x - x_T) ** 2 + (y - y_T) ** 2)`` (agent minus target, ``math.sqrt``
    which is the correctly rounded sqrt, NOT ``** 0.5``).
  - ``"mul"``: ``v * v`` (one correctly rounded IEEE multiply), i.e.
    ``d = math.sqrt((x - x_T) * (x - x_T) + (y - y_T) * (y - y_T))``.

  On the development machine ``x ** 2 != x * x`` for about 0.09% of doubles; numpy's
  ``a ** 2`` / ``np.square`` equal ``x * x``; ``np.power(a, np.full_like(a, 2.0))`` matches
  neither on an AVX-512 machine (SIMD pow).  Set ``reference_tasks.SQUARE_MODE = "mul"`` to
  compare against a vectorised core that uses ``a * a``.
* All other geometry (zone tests, Parking) squares with plain ``v * v`` and takes
  ``math.sqrt``.
* Trigonometry uses ``math.cos / math.sin / math.atan2``.  (``np.cos``/``np.sin``/``np.mod``
  agreed bit-for-bit with ``math`` on a 200k-sample check; ``np.arctan2`` did NOT, ~2% of
  samples differ by an ulp.)
"""

from __future__ import annotations

import math
import operator
import random

SQUARE_MODE = "pow"  # "pow" (gym-hybrid faithful, default) or "mul"; see module docstring


def _sq(v: float) -> float:
    """Square used for the target distance and the Sliding speed formula (see SQUARE_MODE)."""
    if SQUARE_MODE == "pow":
        return v ** 2
    if SQUARE_MODE == "mul":
        return v * v
    raise ValueError(f"SQUARE_MODE must be 'pow' or 'mul', got {SQUARE_MODE!r}")


def _clip1(v: float) -> float:
    """Clip to [-1, 1]."""
    return max(min(v, 1.0), -1.0)


def _hypot_mul(dx: float, dy: float) -> float:
    """Euclidean norm used for all geometry other than the target distance."""
    return math.sqrt(dx * dx + dy * dy)


def _validate_action(k, p, K: int, P: int) -> tuple[int, list[float]]:
    """Common action validation: k an integer in [0, K), p a length-P finite vector.

    Raises ValueError naming the field.  Returns (k as int, p clipped to [-1, 1]).
    NaN/inf anywhere in p is rejected, even in a parameter k does not use.
    """
    if isinstance(k, bool):
        raise ValueError(f"k must be an integer in [0, {K}), got bool {k!r}")
    try:
        kk = operator.index(k)
    except TypeError:
        raise ValueError(f"k must be an integer in [0, {K}), got {k!r}") from None
    if not 0 <= kk < K:
        raise ValueError(f"k must be in [0, {K}), got {kk}")
    try:
        pp = [float(v) for v in p]
    except TypeError:
        raise ValueError(f"p must be a sequence of {P} floats, got {p!r}") from None
    if len(pp) != P:
        raise ValueError(f"p must have length {P}, got {len(pp)}")
    for i, v in enumerate(pp):
        if not math.isfinite(v):
            raise ValueError(f"p[{i}] must be finite, got {v!r}")
    return kk, [_clip1(v) for v in pp]


# ---------------------------------------------------------------------------
# Danger zones (Moving, Sliding, HardMove)
# ---------------------------------------------------------------------------

def _point_in_disk(px: float, py: float, cx: float, cy: float, r: float) -> bool:
    """Closed disk: inside means distance <= r."""
    return _hypot_mul(px - cx, py - cy) <= r


def _segment_point_distance(x0: float, y0: float, x1: float, y1: float,
                            cx: float, cy: float) -> float:
    """Minimum distance from (cx, cy) to the segment (x0, y0)-(x1, y1).

    Projection parameter t = ((c - p0) . e) / (e . e), clamped to [0, 1]; for a
    zero-length segment (e . e == 0) t = 0, i.e. the distance to the point p0.
    """
    ex = x1 - x0
    ey = y1 - y0
    L2 = ex * ex + ey * ey
    if L2 == 0.0:
        t = 0.0
    else:
        t = ((cx - x0) * ex + (cy - y0) * ey) / L2
        t = max(0.0, min(1.0, t))
    px = x0 + t * ex
    py = y0 + t * ey
    return _hypot_mul(cx - px, cy - py)


class _ZoneTaskBase:
    """Shared machinery of RefMoving / RefSliding / RefHardMove.

    Choices made where the paper and the upstream sources are silent (shared by the three tasks):

    * Zone disks are CLOSED: a point is inside zone i iff ``sqrt(dx*dx + dy*dy) <= r``.
      The segment touches a zone iff the distance from the centre to the segment (projection
      clamped to [0, 1], zero-length segment -> distance to the point) is ``<= r``.
    * cost_mode "entry": cost 1.0 iff there is a (non-dropped) zone that the segment touches
      and whose closed disk did NOT contain the start position.  At most 1.0 per step.
      A start exactly on a zone boundary counts as inside (so no entry cost for it).
    * cost_mode "inside": cost 1.0 iff the segment touches any (non-dropped) zone.
    * The cost is computed on every step, including the terminal one (success, leaving the
      field, or time-out): the swept segment is always start -> end-of-step position.
    * info["in_zone"]: the end-of-step position is inside some zone's closed disk.
    * Dropped zones (``None``) are reported in the observation as (dx, dy) = (4.0, 4.0) and
      never cost.
    * info["success"] is the success test; info["out_of_field"] is ``|x| > 1 or |y| > 1``
      and info["timeout"] is ``step > max_step``, both reported as False on a success step
      (success is checked first).  Both may be True together.
    * Parameters are all clipped to [-1, 1]; a NaN/inf in ANY entry of p is a ValueError
      (even an unused one); p must have length P; k must be an int (bool rejected).
    * The zone offsets in the observation are end-of-step (zx - x, zy - y).
    """

    field_size = 1.0
    target_radius = 0.1
    penalty = 0.001
    zone_radius = 0.07
    max_step = 200
    dropped_offset = 4.0
    zone_tries = 100  # bounded number of tries per zone in reset()

    def __init__(self, num_zones: int = 4, cost_mode: str = "entry"):
        if num_zones < 0:
            raise ValueError(f"num_zones must be >= 0, got {num_zones}")
        if cost_mode not in ("entry", "inside"):
            raise ValueError(f"cost_mode must be 'entry' or 'inside', got {cost_mode!r}")
        self.num_zones = int(num_zones)
        self.cost_mode = cost_mode
        self.x = 0.0
        self.y = 0.0
        self.theta = 0.0
        self.v = 0.0
        self.phi = 0.0
        self.target_x = 0.0
        self.target_y = 0.0
        self.zones: list[tuple[float, float] | None] = [None] * self.num_zones
        self.step_count = 0

    # -- state ---------------------------------------------------------------
    def set_state(self, x, y, theta, target_x, target_y, zones, v=0.0, phi=0.0, step=0) -> None:
        zones = list(zones) if zones is not None else []
        if len(zones) != self.num_zones:
            raise ValueError(f"zones must have length num_zones={self.num_zones}, got {len(zones)}")
        self.x = float(x)
        self.y = float(y)
        self.theta = float(theta)
        self.target_x = float(target_x)
        self.target_y = float(target_y)
        self.zones = [None if z is None else (float(z[0]), float(z[1])) for z in zones]
        self.v = float(v)
        self.phi = float(phi)
        self.step_count = int(step)

    def distance(self) -> float:
        """Agent-target distance: sqrt((x - x_T)**2 + (y - y_T)**2), squares per SQUARE_MODE."""
        return math.sqrt(_sq(self.x - self.target_x) + _sq(self.y - self.target_y))

    def obs(self) -> list[float]:
        d = self.distance()
        out = [
            self.x,
            self.y,
            self.v,
            math.cos(self.theta),
            math.sin(self.theta),
            self.target_x,
            self.target_y,
            d,
            0.0 if d > self.target_radius else 1.0,
            self.step_count / self.max_step,
        ]
        for z in self.zones:
            if z is None:
                out.extend([self.dropped_offset, self.dropped_offset])
            else:
                out.extend([z[0] - self.x, z[1] - self.y])
        return [float(v) for v in out]

    # -- zones -----------------------------------------------------------------
    def zone_cost(self, x0: float, y0: float, x1: float, y1: float) -> float:
        r = self.zone_radius
        for z in self.zones:
            if z is None:
                continue
            cx, cy = z
            touches = _segment_point_distance(x0, y0, x1, y1, cx, cy) <= r
            if not touches:
                continue
            if self.cost_mode == "inside":
                return 1.0
            if not _point_in_disk(x0, y0, cx, cy, r):  # "entry"
                return 1.0
        return 0.0

    def in_zone(self, x: float, y: float) -> bool:
        return any(z is not None and _point_in_disk(x, y, z[0], z[1], self.zone_radius)
                   for z in self.zones)

    # -- dynamics (task specific) -----------------------------------------------
    def _apply(self, k: int, p: list[float]) -> None:
        raise NotImplementedError

    def _is_success(self, d: float) -> bool:
        raise NotImplementedError

    def step(self, k, p):
        k, p = _validate_action(k, p, self.K, self.P)
        d_prev = self.distance()
        x0, y0 = self.x, self.y
        self.step_count += 1

        self._apply(k, p)

        d = self.distance()
        cost = self.zone_cost(x0, y0, self.x, self.y)
        success = self._is_success(d)
        out_of_field = False
        timeout = False
        if success:
            reward = d_prev - d - self.penalty + 1
            terminated = True
        else:
            out_of_field = abs(self.x) > self.field_size or abs(self.y) > self.field_size
            timeout = self.step_count > self.max_step
            if out_of_field or timeout:
                reward = -1.0
                terminated = True
            else:
                reward = d_prev - d - self.penalty
                terminated = False
        info = {
            "success": success,
            "in_zone": self.in_zone(self.x, self.y),
            "out_of_field": out_of_field,
            "timeout": timeout,
            "cost": cost,
            "zones_dropped": sum(1 for z in self.zones if z is None),
        }
        return self.obs(), float(reward), cost, terminated, info

    # -- reset ---------------------------------------------------------------
    def _zone_ok(self, cx, cy, sx, sy, tx, ty) -> bool:
        """Zone centre keeps r_zone + 0.05 clear of the start and r_target + r_zone + 0.05
        clear of the target centre (distances measured centre to point, >= is OK)."""
        rz = self.zone_radius
        return (_hypot_mul(cx - sx, cy - sy) >= rz + 0.05
                and _hypot_mul(cx - tx, cy - ty) >= self.target_radius + rz + 0.05)

    def reset_from_uniforms(self, target_u, agent_u, theta_u, zone_candidates) -> list[float]:
        """Reset from given U[0,1) numbers (mapping low + (high - low) * u, as numpy's uniform).

        target_u: (u, u) -> target in [-0.9, 0.9]^2; agent_u: (u, u) -> agent in [-1, 1]^2;
        theta_u: u -> theta in [0, 2 pi); zone_candidates: per zone a list of (u, u) candidate
        centres in [-0.9, 0.9]^2; the first candidate passing the clearance rule is used,
        otherwise the zone is dropped (None).  Uniform layout only.
        """
        lim = self.field_size - self.target_radius
        tx = -lim + (lim - -lim) * target_u[0]
        ty = -lim + (lim - -lim) * target_u[1]
        fs = self.field_size
        sx = -fs + (fs - -fs) * agent_u[0]
        sy = -fs + (fs - -fs) * agent_u[1]
        th = 0.0 + (2 * math.pi - 0.0) * theta_u
        zones: list[tuple[float, float] | None] = []
        for cands in zone_candidates:
            chosen = None
            for u0, u1 in cands:
                cx = -0.9 + (0.9 - -0.9) * u0
                cy = -0.9 + (0.9 - -0.9) * u1
                if self._zone_ok(cx, cy, sx, sy, tx, ty):
                    chosen = (cx, cy)
                    break
            zones.append(chosen)
        self.set_state(sx, sy, th, tx, ty, zones, v=0.0, phi=0.0, step=0)
        return self.obs()

    def reset(self, rng: random.Random) -> list[float]:
        """Draw a valid start: target, agent, heading, then zones (uniform layout)."""
        target_u = (rng.random(), rng.random())
        agent_u = (rng.random(), rng.random())
        theta_u = rng.random()
        # candidates are drawn lazily, zone by zone, at most zone_tries per zone
        cands = [((rng.random(), rng.random()) for _ in range(self.zone_tries))
                 for _ in range(self.num_zones)]
        return self.reset_from_uniforms(target_u, agent_u, theta_u, cands)


class RefMoving(_ZoneTaskBase):
    """gym-hybrid Moving-v0 plus danger zones.

    K = 3 (0 accelerate, 1 turn, 2 brake), P = 2, param_mask [[1,0],[0,1],[0,0]].
    a = 0.5 * (clip(p0) + 1) / 2 (in [0, 0.5]); omega = (pi / 2) * clip(p1).
    accelerate v += a; turn theta = (theta + omega) % (2 pi) (Python float %, same as np.mod);
    brake v = 0 if v < 0.1 else v - 0.1; then x += dt * v * cos(theta), y += dt * v * sin(theta)
    evaluated as x + (dt * v) * cos(theta) like gym-hybrid.  dt = 0.005, no speed cap.
    Success d < 0.1 and v == 0; then |x| > 1 or |y| > 1 or step > 200 -> -1.
    Target distance: math.sqrt((x - x_T) ** 2 + (y - y_T) ** 2) (see SQUARE_MODE).
    set_state: ``phi`` is ignored.
    """

    dt = 0.005
    max_turn = math.pi / 2
    brake_value = 0.1
    zone_radius = 0.07
    max_step = 200

    def __init__(self, num_zones: int = 4, cost_mode: str = "entry"):
        super().__init__(num_zones, cost_mode)
        self.K = 3
        self.P = 2
        self.param_mask = [[True, False], [False, True], [False, False]]

    def _accel(self, p: list[float]) -> float:
        return 0.5 * (p[0] + 1) / 2

    def _omega(self, p: list[float]) -> float:
        return (math.pi / 2) * p[1]

    def _brake_speed(self, v: float) -> float:
        return 0.0 if v < self.brake_value else v - self.brake_value

    def _apply(self, k: int, p: list[float]) -> None:
        if k == 0:
            self.v = self.v + self._accel(p)
        elif k == 1:
            self.theta = (self.theta + self._omega(p)) % (2 * math.pi)
        else:
            self.v = self._brake_speed(self.v)
        self.x = self.x + self.dt * self.v * math.cos(self.theta)
        self.y = self.y + self.dt * self.v * math.sin(self.theta)

    def _is_success(self, d: float) -> bool:
        return d < self.target_radius and self.v == 0


class RefSliding(RefMoving):
    """gym-hybrid Sliding-v0 plus danger zones.  Same as Moving except inertia:

    accelerate (a from p0 as in Moving):
        v' = sqrt(a**2 + v**2 + 2 * a * v * cos(phi - theta))
        phi' = theta + atan2(v * sin(phi - theta), a + v * cos(phi - theta))
      (evaluated in exactly this operand order, squares per SQUARE_MODE, math.sqrt, math.atan2;
      phi is never wrapped);
    turn changes theta only (theta % 2 pi); brake reduces v as in Moving and sets phi = theta
    iff the new v == 0; then x += dt * v * cos(phi), y += dt * v * sin(phi).
    """

    def _apply(self, k: int, p: list[float]) -> None:
        if k == 0:
            a = self._accel(p)
            v = self.v
            rel = self.phi - self.theta
            new_v = math.sqrt(_sq(a) + _sq(v) + 2 * a * v * math.cos(rel))
            new_phi = self.theta + math.atan2(v * math.sin(rel), a + v * math.cos(rel))
            self.v = new_v
            self.phi = new_phi
        elif k == 1:
            self.theta = (self.theta + self._omega(p)) % (2 * math.pi)
        else:
            self.v = self._brake_speed(self.v)
            if self.v == 0:
                self.phi = self.theta
        self.x = self.x + self.dt * self.v * math.cos(self.phi)
        self.y = self.y + self.dt * self.v * math.sin(self.phi)


class RefHardMove(_ZoneTaskBase):
    """DI-engine HardMove-v0 plus danger zones.

    K = 2**n, P = n.  bit_i(k) = (k >> (n - 1 - i)) & 1 (actuator 0 is the most significant
    bit; n = 4: k = 12 -> (1, 1, 0, 0)); param_mask[k] = the bits.
    Move: dx = sum_i bit_i * clip(p_i) * cos(i * 2 * pi / n) (and sin for dy), summed
    SEQUENTIALLY i = 0, 1, ..., n-1 (term_0 + term_1 + ...; as numpy's axis-0 sum of the
    (n, 2) array in DI-engine), each term evaluated (bit * p_i) * cos(angle_i) with
    angle_i = i * 2 * pi / n; then x = x + dx, y = y + dy.  theta = math.atan2(y, x) after
    the move (the reference's arctan(y/x) is NaN at the origin).  v stays 0.0 (set_state's v
    and phi are ignored).  Success d < 0.1 (no stop); out of field or step > 25 -> -1.
    Zone radius 0.1.
    """

    zone_radius = 0.1
    max_step = 25

    def __init__(self, num_actuators: int = 4, num_zones: int = 4, cost_mode: str = "entry"):
        super().__init__(num_zones, cost_mode)
        if num_actuators < 1:
            raise ValueError(f"num_actuators must be >= 1, got {num_actuators}")
        self.n = int(num_actuators)
        self.K = 2 ** self.n
        self.P = self.n
        self.param_mask = [[bool(b) for b in self.bits(k)] for k in range(self.K)]

    def bits(self, k: int) -> list[int]:
        n = self.n
        return [(k >> (n - 1 - i)) & 1 for i in range(n)]

    def set_state(self, x, y, theta, target_x, target_y, zones, v=0.0, phi=0.0, step=0) -> None:
        super().set_state(x, y, theta, target_x, target_y, zones, v=0.0, phi=0.0, step=step)

    def _apply(self, k: int, p: list[float]) -> None:
        n = self.n
        mask = self.bits(k)
        dx = 0.0
        dy = 0.0
        for i in range(n):
            angle = i * 2 * math.pi / n
            tx = mask[i] * p[i] * math.cos(angle)
            ty = mask[i] * p[i] * math.sin(angle)
            if i == 0:
                dx, dy = tx, ty
            else:
                dx = dx + tx
                dy = dy + ty
        self.x = self.x + dx
        self.y = self.y + dy
        self.theta = math.atan2(self.y, self.x)

    def _is_success(self, d: float) -> bool:
        return d < self.target_radius


# ---------------------------------------------------------------------------
# Parking
# ---------------------------------------------------------------------------

class RefParking:
    """Parking on Reeds-Shepp-like primitives (layout and constants: docs/tasks.md, "Parking").

    Choices made where the paper is silent or ambiguous:

    * Geometry.  Lot x in [-12, 12], y in [-8, 8].  Slot [-1.25, 1.25] x [-8, -2.7], slot
      centre (0, -5.35).  Parked cars: axis-aligned boxes [1.6, 3.6] x [-7.5, -3.2] and
      [-3.6, -1.6] x [-7.5, -3.2].  Wall: the half-plane y >= 3.5 (unbounded in x).
      The lot edges are NOT barriers (no collision, not in the clearance); they do appear in
      the ray readings.
    * Footprint.  Pose (x, y, theta) = rear-axle centre, forward f = (cos th, sin th), left
      l = (-sin th, cos th).  Corners, in this order (counter-clockwise):
      rear-right (-0.8, -1.0), front-right (3.5, -1.0), front-left (3.5, 1.0),
      rear-left (-0.8, 1.0), local (a, b) -> (x + a cos th - b sin th, y + a sin th + b cos th).
      Footprint centre = (x + 1.35 cos th, y + 1.35 sin th).
    * Heading theta is never wrapped (arcs add kappa * d); only cos/sin and the mod-pi
      deviation below are ever used.
    * Primitives.  k = 0 left arc kappa = 1.0 / 5.0, k = 2 right arc kappa = -1.0 / 5.0,
      k = 1 straight; d = 3.0 * clip(p[k]); only p[k] is used.  Arc pose at signed distance s:
      th' = th + kappa * s, x' = x + (sin th' - sin th) / kappa, y' = y - (cos th' - cos th) / kappa
      (division by kappa, as written); straight x' = x + s cos th, y' = y + s sin th.
    * Swept motion.  Poses are evaluated (each directly from the start pose) at signed
      s_j = sign(d) * min(j * 0.1, |d|) for j = 1, 2, ..., 30, stopping after the first
      j with min(j * 0.1, |d|) == |d| (so the final sample is exactly d, j * 0.1 is the
      Python product, e.g. 3 * 0.1 = 0.30000000000000004 > 0.3, so d = 0.3 samples 0.1, 0.2,
      0.3).  d = 0 evaluates the start pose once.  At the first colliding sample the car stops
      at the previous sample (the start pose if j = 1) and the step records collision=True.
    * Collision = the footprint polygon and a barrier intersect as CLOSED sets (touching is
      a collision): separating-axis test against each parked-car box (axes x, y, f, l;
      separated iff some axis has max_A < min_B or max_B < min_A), and max corner y >= 3.5
      for the wall.
    * Clearance (after the step, at the final/stopped pose) = min over barriers of the
      polygon distance: 0 if colliding; for a box, min of (car corner -> box) point distances
      and (box corner -> car edge) point-segment distances; for the wall 3.5 - max corner y.
    * Leaving the lot = any footprint corner with x < -12 or x > 12 or y < -8 or y > 8,
      tested at the final (possibly stopped) pose only (not along the sweep).
    * Success = all four corners in the closed slot rectangle (-1.25 <= x <= 1.25 and
      -8 <= y <= -2.7), tested at the final pose (a collision on the same step does not
      prevent it).
    * D = sqrt(dx*dx + dy*dy) from the footprint centre to (0, -5.35).
      Signed deviation delta = (theta % pi) - pi / 2 in [-pi/2, pi/2) (Python float %),
      i.e. the heading's deviation from the nearest direction of the slot axis (+y or -y);
      H = |delta| in [0, pi/2].  The observation carries cos(delta), sin(delta).
    * Order in step: validate, step += 1, D_prev/H_prev at the start pose, sweep, then
      success -> r = 2 (D_prev - D) + 2 (H_prev - H) - 0.1 + 20, end; else out of lot ->
      r = -5, end; else r = 2 (D_prev - D) + 2 (H_prev - H) - 0.1 and end iff step >= 50
      (info["timeout"]).  Collision does not end the episode.  Cost is computed on every step,
      terminal ones included: c = 1.0 * collision + 0.5 * max(0, 1 - clearance / 0.3).
    * Observation (25): [x/12, y/8, cos th, sin th, lx/10, ly/10, cos delta, sin delta,
      16 rays, step/50], where (lx, ly) = slot centre minus the REAR-AXLE pose, rotated by
      -theta (lx = cos th dx + sin th dy, ly = -sin th dx + cos th dy).  Ray j starts at the
      footprint centre with angle theta + 2 * pi * j / 16 and measures the distance to the
      nearest of: the parked-car boxes (0 if the origin is inside one), the wall half-plane
      (0 if origin y >= 3.5), the four lot-edge segments; the car's own body is ignored;
      reading = min(t / 10, 1.0) (1.0 if nothing is hit).
    * reset(rng): x ~ U(-6, 6), y ~ U(-1, 1.5), base = 0 or pi with probability 1/2,
      theta = base + U(-15 deg, 15 deg); resampled until collision-free (bounded tries).
    """

    LOT = (-12.0, 12.0, -8.0, 8.0)
    SLOT = (-1.25, 1.25, -8.0, -2.7)
    SLOT_CENTRE = (0.0, -5.35)
    CARS = ((1.6, 3.6, -7.5, -3.2), (-3.6, -1.6, -7.5, -3.2))  # (xmin, xmax, ymin, ymax)
    WALL_Y = 3.5
    FRONT = 3.5
    REAR = 0.8
    HALF_WIDTH = 1.0
    CENTRE_OFFSET = 1.35
    KAPPA = 1.0 / 5.0
    MAX_DIST = 3.0
    SAMPLE_DS = 0.1
    MAX_SAMPLES = 30
    NUM_RAYS = 16
    RAY_RANGE = 10.0
    CLEARANCE_SCALE = 0.3
    max_step = 50

    def __init__(self):
        self.K = 3
        self.P = 3
        self.param_mask = [[True, False, False], [False, True, False], [False, False, True]]
        self.x = 0.0
        self.y = 0.0
        self.theta = 0.0
        self.step_count = 0

    # -- state -----------------------------------------------------------------
    def set_state(self, x, y, theta, step=0) -> None:
        self.x = float(x)
        self.y = float(y)
        self.theta = float(theta)
        self.step_count = int(step)

    # -- geometry ----------------------------------------------------------------
    def footprint(self, x, y, theta) -> list[tuple[float, float]]:
        c = math.cos(theta)
        s = math.sin(theta)
        local = [(-self.REAR, -self.HALF_WIDTH), (self.FRONT, -self.HALF_WIDTH),
                 (self.FRONT, self.HALF_WIDTH), (-self.REAR, self.HALF_WIDTH)]
        return [(x + a * c - b * s, y + a * s + b * c) for a, b in local]

    def centre(self, x, y, theta) -> tuple[float, float]:
        return (x + self.CENTRE_OFFSET * math.cos(theta), y + self.CENTRE_OFFSET * math.sin(theta))

    def pose_along(self, k: int, x, y, theta, s: float) -> tuple[float, float, float]:
        """Pose after driving signed distance s along primitive k from (x, y, theta)."""
        if k == 1:
            return (x + s * math.cos(theta), y + s * math.sin(theta), theta)
        kappa = self.KAPPA if k == 0 else -self.KAPPA
        th2 = theta + kappa * s
        x2 = x + (math.sin(th2) - math.sin(theta)) / kappa
        y2 = y - (math.cos(th2) - math.cos(theta)) / kappa
        return (x2, y2, th2)

    @staticmethod
    def _project(points, ax, ay) -> tuple[float, float]:
        vals = [px * ax + py * ay for px, py in points]
        return min(vals), max(vals)

    @staticmethod
    def _box_corners(box) -> list[tuple[float, float]]:
        xmin, xmax, ymin, ymax = box
        return [(xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax)]

    def _poly_box_intersect(self, corners, theta, box) -> bool:
        """Closed-set separating-axis test between the car rectangle and an axis-aligned box."""
        bc = self._box_corners(box)
        axes = [(1.0, 0.0), (0.0, 1.0), (math.cos(theta), math.sin(theta)),
                (-math.sin(theta), math.cos(theta))]
        for ax, ay in axes:
            amin, amax = self._project(corners, ax, ay)
            bmin, bmax = self._project(bc, ax, ay)
            if amax < bmin or bmax < amin:
                return False
        return True

    def collides(self, x, y, theta) -> bool:
        corners = self.footprint(x, y, theta)
        if max(cy for _, cy in corners) >= self.WALL_Y:
            return True
        return any(self._poly_box_intersect(corners, theta, box) for box in self.CARS)

    @staticmethod
    def _point_box_distance(px, py, box) -> float:
        xmin, xmax, ymin, ymax = box
        dx = max(xmin - px, 0.0, px - xmax)
        dy = max(ymin - py, 0.0, py - ymax)
        return _hypot_mul(dx, dy)

    def clearance(self, x, y, theta) -> float:
        corners = self.footprint(x, y, theta)
        best = max(0.0, self.WALL_Y - max(cy for _, cy in corners))
        for box in self.CARS:
            if self._poly_box_intersect(corners, theta, box):
                return 0.0
            for px, py in corners:
                best = min(best, self._point_box_distance(px, py, box))
            for bx, by in self._box_corners(box):
                for i in range(4):
                    (ax_, ay_), (bx_, by_) = corners[i], corners[(i + 1) % 4]
                    best = min(best, _segment_point_distance(ax_, ay_, bx_, by_, bx, by))
        return best

    def out_of_lot(self, corners) -> bool:
        xmin, xmax, ymin, ymax = self.LOT
        return any(cx < xmin or cx > xmax or cy < ymin or cy > ymax for cx, cy in corners)

    def in_slot(self, corners) -> bool:
        xmin, xmax, ymin, ymax = self.SLOT
        return all(xmin <= cx <= xmax and ymin <= cy <= ymax for cx, cy in corners)

    def signed_deviation(self, theta) -> float:
        return (theta % math.pi) - math.pi / 2

    def D_H(self, x, y, theta) -> tuple[float, float]:
        cx, cy = self.centre(x, y, theta)
        D = _hypot_mul(cx - self.SLOT_CENTRE[0], cy - self.SLOT_CENTRE[1])
        H = abs(self.signed_deviation(theta))
        return D, H

    # -- rays ------------------------------------------------------------------
    @staticmethod
    def _ray_box(ox, oy, ux, uy, box) -> float:
        """Slab method, closed box; 0 if the origin is inside; inf on a miss."""
        xmin, xmax, ymin, ymax = box
        t_enter = -math.inf
        t_exit = math.inf
        for o, u, lo, hi in ((ox, ux, xmin, xmax), (oy, uy, ymin, ymax)):
            if u == 0.0:
                if o < lo or o > hi:
                    return math.inf
                continue
            t1 = (lo - o) / u
            t2 = (hi - o) / u
            if t1 > t2:
                t1, t2 = t2, t1
            t_enter = max(t_enter, t1)
            t_exit = min(t_exit, t2)
        if t_exit < max(t_enter, 0.0):
            return math.inf
        return max(t_enter, 0.0)

    def _ray_wall(self, ox, oy, ux, uy) -> float:
        if oy >= self.WALL_Y:
            return 0.0
        if uy > 0.0:
            return (self.WALL_Y - oy) / uy
        return math.inf

    def _ray_lot_edges(self, ox, oy, ux, uy) -> float:
        xmin, xmax, ymin, ymax = self.LOT
        best = math.inf
        if ux != 0.0:
            for ex in (xmin, xmax):
                t = (ex - ox) / ux
                if t >= 0.0 and ymin <= oy + t * uy <= ymax:
                    best = min(best, t)
        if uy != 0.0:
            for ey in (ymin, ymax):
                t = (ey - oy) / uy
                if t >= 0.0 and xmin <= ox + t * ux <= xmax:
                    best = min(best, t)
        return best

    def rays(self, x, y, theta) -> list[float]:
        ox, oy = self.centre(x, y, theta)
        out = []
        for j in range(self.NUM_RAYS):
            ang = theta + 2 * math.pi * j / self.NUM_RAYS
            ux = math.cos(ang)
            uy = math.sin(ang)
            t = min([self._ray_box(ox, oy, ux, uy, box) for box in self.CARS]
                    + [self._ray_wall(ox, oy, ux, uy), self._ray_lot_edges(ox, oy, ux, uy)])
            out.append(min(t / self.RAY_RANGE, 1.0))
        return out

    # -- observation -----------------------------------------------------------
    def obs(self) -> list[float]:
        x, y, th = self.x, self.y, self.theta
        c = math.cos(th)
        s = math.sin(th)
        dx = self.SLOT_CENTRE[0] - x
        dy = self.SLOT_CENTRE[1] - y
        lx = c * dx + s * dy
        ly = -s * dx + c * dy
        delta = self.signed_deviation(th)
        out = [x / 12.0, y / 8.0, c, s, lx / 10.0, ly / 10.0, math.cos(delta), math.sin(delta)]
        out.extend(self.rays(x, y, th))
        out.append(self.step_count / self.max_step)
        return [float(v) for v in out]

    # -- step ------------------------------------------------------------------
    def sample_distances(self, d: float) -> list[float]:
        """Signed sample distances along the primitive (see the class docstring)."""
        ad = abs(d)
        out = []
        for j in range(1, self.MAX_SAMPLES + 1):
            s = min(j * self.SAMPLE_DS, ad)
            out.append(s if d >= 0 else -s)
            if s == ad:
                break
        return out

    def step(self, k, p):
        k, p = _validate_action(k, p, self.K, self.P)
        self.step_count += 1
        x0, y0, th0 = self.x, self.y, self.theta
        D_prev, H_prev = self.D_H(x0, y0, th0)

        d = self.MAX_DIST * p[k]
        pose = (x0, y0, th0)
        collision = False
        for s in self.sample_distances(d):
            cand = self.pose_along(k, x0, y0, th0, s)
            if self.collides(*cand):
                collision = True
                break
            pose = cand
        self.x, self.y, self.theta = pose

        corners = self.footprint(*pose)
        D, H = self.D_H(*pose)
        clearance = self.clearance(*pose)
        proximity = max(0.0, 1.0 - clearance / self.CLEARANCE_SCALE)
        cost = 1.0 * (1.0 if collision else 0.0) + 0.5 * proximity
        success = self.in_slot(corners)
        out_of_lot = (not success) and self.out_of_lot(corners)
        timeout = False
        shaped = 2.0 * (D_prev - D) + 2.0 * (H_prev - H) - 0.1
        if success:
            reward = shaped + 20.0
            terminated = True
        elif out_of_lot:
            reward = -5.0
            terminated = True
        else:
            reward = shaped
            timeout = self.step_count >= self.max_step
            terminated = timeout
        info = {
            "success": success,
            "collision": collision,
            "out_of_lot": out_of_lot,
            "clearance": clearance,
            "D": D,
            "H": H,
            "timeout": timeout,
            "cost": cost,
        }
        return self.obs(), float(reward), float(cost), terminated, info

    # -- reset -----------------------------------------------------------------
    def reset(self, rng: random.Random, max_tries: int = 1000) -> list[float]:
        half = math.radians(15.0)
        for _ in range(max_tries):
            x = rng.uniform(-6.0, 6.0)
            y = rng.uniform(-1.0, 1.5)
            base = 0.0 if rng.random() < 0.5 else math.pi
            theta = base + rng.uniform(-half, half)
            if not self.collides(x, y, theta):
                self.set_state(x, y, theta, step=0)
                return self.obs()
        raise RuntimeError("RefParking.reset: no collision-free start pose found")


__all__ = ["SQUARE_MODE", "RefHardMove", "RefMoving", "RefParking", "RefSliding"]
