"""The shared core of the point-agent tasks (Moving, Sliding, HardMove).

The three gym-hybrid tasks share field, target, spawn, reward, termination and the
10-value observation; they differ only in how one action moves the agent (``_move``) and in
the success test. Danger zones (docs/tasks.md) are added on top: ``num_zones=0`` is the
reference task exactly.

Arithmetic notes (why the code looks the way it does): squares are written ``a * a``, which
matches Python's scalar ``x * x`` bit for bit, whereas numpy's ``a ** 2`` and ``np.power``
differ from Python's ``x ** 2`` in a fraction of a percent of values; operations keep the
left-to-right order of the reference formulas so a plain-Python implementation agrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import numpy as np

from chpo_core.tasks import zones
from chpo_core.tasks.base import HybridTask, StepOutput, TaskSpec

FIELD = 1.0
"""The field is ``[-FIELD, FIELD]^2``; leaving it ends the episode with reward -1."""
TARGET_RADIUS = 0.1
TARGET_SPAWN = 0.9
"""Target centre ~ U([-0.9, 0.9]^2)."""
STEP_PENALTY = 0.001
NUM_BASE_OBS = 10
LIDAR_BINS = 16
"""``zone_obs="lidar"``: angular bins around the heading (Safety-Gymnasium's hazard lidar
uses 16 as well)."""
LIDAR_RANGE = 0.5
"""``zone_obs="lidar"``: a zone edge farther than this shows 0 (about 50 steps at speed 2)."""
ZONE_OBS = ("offsets", "geometry", "lidar")


class PointState(NamedTuple):
    """Array state of ``N`` point-agent envs (float64 unless noted)."""

    x: np.ndarray
    y: np.ndarray
    v: np.ndarray
    """Speed (Moving, Sliding); always 0 in HardMove."""
    theta: np.ndarray
    """Heading in ``[0, 2 pi)`` (HardMove: ``atan2(y, x)``)."""
    phi: np.ndarray
    """Direction of motion (Sliding only; equals ``theta`` elsewhere)."""
    cos_theta: np.ndarray
    """``cos(theta)`` and ``sin(theta)``, kept so trigonometry runs only for envs that turn."""
    sin_theta: np.ndarray
    cos_phi: np.ndarray
    sin_phi: np.ndarray
    target: np.ndarray
    """``(N, 2)`` target centre."""
    dist: np.ndarray
    """Agent-target distance (kept so each step computes it once)."""
    zone_x: np.ndarray
    """``(N, Z)`` zone centres; dropped zones hold ``DROPPED_OFFSET``."""
    zone_y: np.ndarray
    zone_valid: np.ndarray
    """``(N, Z)`` bool."""
    zone_inside: np.ndarray
    """``(N, Z)`` bool: the agent is inside that zone's disk (the entry test needs it)."""
    zone_clearance: np.ndarray
    """``(N,)`` lower bound on the distance to the nearest zone disk (see ``zone_cost``)."""
    step: np.ndarray
    """``(N,)`` int64 step counter."""

    @property
    def zone_centres(self) -> np.ndarray:
        """``(N, Z, 2)`` zone centres."""
        return np.stack([self.zone_x, self.zone_y], axis=-1)


def distance(x: np.ndarray, y: np.ndarray, target: np.ndarray) -> np.ndarray:
    # sqrt(dx * dx + dy * dy) in place in the two temporaries (an allocation costs about as
    # much as the arithmetic at 4096 envs).
    dx = x - target[:, 0]
    dy = y - target[:, 1]
    dx *= dx
    dy *= dy
    dx += dy
    return np.sqrt(dx, out=dx)


@dataclass(frozen=True)
class PointTask(HybridTask[PointState]):
    """Parameters common to the point-agent tasks. Subclasses set the class constants."""

    num_zones: int = 4
    """Number of circular danger zones (0 reproduces the reference task)."""
    cost_mode: str = "entry"
    """``"entry"``: cost 1 per zone entry (the paper); ``"inside"``: 1 per step touching a zone."""
    zone_layout: str = "uniform"
    """``"uniform"`` zone centres, or ``"blocking"``: zone 0 across the start-target path."""
    zone_obs: str = "offsets"
    """``"offsets"``: each zone centre minus the position, in placement order; ``"geometry"``:
    the zones nearest first, each as its offset, its clearance (distance to the centre minus
    the radius) and the clearance of the straight segment agent -> target (4 values a zone);
    ``"lidar"``: ``LIDAR_BINS`` values around the heading, each the proximity of the nearest
    zone edge in that direction (Safety-Gymnasium's egocentric hazard lidar), in place of
    the offsets."""

    name: ClassVar[str]
    max_step: ClassVar[int]
    zone_radius: ClassVar[float]
    phi_is_theta: ClassVar[bool] = True
    """The agent moves along its heading (Moving, HardMove): the step returns one array for
    ``theta`` and ``phi`` (and their cos/sin), and so does the reset, which lets the
    auto-reset write them once. Sliding, where they differ, resets ``phi`` to 0."""

    def __post_init__(self) -> None:
        if self.zone_obs not in ZONE_OBS:
            raise ValueError(f"zone_obs must be one of {ZONE_OBS}, got {self.zone_obs!r}")
        if not isinstance(self.num_zones, (int, np.integer)) or self.num_zones < 0:
            raise ValueError(f"num_zones must be an integer >= 0, got {self.num_zones!r}")
        if self.cost_mode not in zones.COST_MODES:
            raise ValueError(f"cost_mode must be one of {zones.COST_MODES}, got {self.cost_mode!r}")
        if self.zone_layout not in zones.LAYOUTS:
            raise ValueError(
                f"zone_layout must be one of {zones.LAYOUTS}, got {self.zone_layout!r}"
            )

    # -- subclass hooks -------------------------------------------------------------------
    @property
    def num_discrete(self) -> int:
        raise NotImplementedError

    @property
    def num_params(self) -> int:
        raise NotImplementedError

    def param_mask(self) -> np.ndarray:
        raise NotImplementedError

    def fallback_action(self) -> tuple[int, np.ndarray]:
        raise NotImplementedError

    def position_bound(self) -> float:
        """Largest ``|x|`` or ``|y|`` an observation can show (the last step may leave)."""
        raise NotImplementedError

    def speed_bound(self) -> float:
        raise NotImplementedError

    def _move(self, s: PointState, k: np.ndarray, p: np.ndarray) -> PointState:
        """Apply the primitive ``(k, p)``: the new state except ``dist`` and ``step``."""
        raise NotImplementedError

    def _success(self, d: np.ndarray, v: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _step_length(self, moved: PointState) -> np.ndarray | None:
        """Length of the step that led to ``moved`` if cheaper than from the positions (the
        zone broad phase needs it; rounding errors are allowed, see ``zones.zone_cost``)."""
        return None

    def cost_names(self) -> tuple[str, ...]:
        """Names of the cost signals; the zone cost is always first."""
        return ("zone",)

    def extra_costs(self, state: PointState) -> list[np.ndarray]:
        """Further ``(N,)`` cost signals of the state after a step (none by default)."""
        return []

    # -- the contract -----------------------------------------------------------------------
    @property
    def spec(self) -> TaskSpec:  # type: ignore[override]
        pos = self.position_bound()
        offset = max(pos + TARGET_SPAWN, zones.DROPPED_OFFSET)
        low = [-pos, -pos, 0.0, -1, -1, -TARGET_SPAWN, -TARGET_SPAWN, 0.0, 0.0, 0.0]
        high = [pos, pos, self.speed_bound(), 1, 1, TARGET_SPAWN, TARGET_SPAWN,
                math.sqrt(2.0) * (pos + TARGET_SPAWN), 1.0, (self.max_step + 1) / self.max_step]
        if self.zone_obs == "geometry":
            far = 2 * offset
            low += [-offset, -offset, -self.zone_radius, -self.zone_radius] * self.num_zones
            high += [offset, offset, far, far] * self.num_zones
        elif self.zone_obs == "lidar":
            low += [0.0] * self._zone_obs_dim
            high += [1.0] * self._zone_obs_dim
        else:
            low += [-offset] * (2 * self.num_zones)
            high += [offset] * (2 * self.num_zones)
        k, p = self.fallback_action()
        return TaskSpec(
            name=self.name,
            obs_dim=NUM_BASE_OBS + self._zone_obs_dim,
            num_discrete=self.num_discrete,
            num_params=self.num_params,
            param_mask=self.param_mask(),
            obs_low=np.asarray(low, dtype=np.float32),
            obs_high=np.asarray(high, dtype=np.float32),
            max_steps=self.max_step,
            fallback_discrete=k,
            fallback_params=p.astype(np.float32),
            cost_names=self.cost_names(),
            info_keys=("success", "in_zone", "out_of_field", "timeout"),
        )

    @property
    def num_uniforms(self) -> int:  # type: ignore[override]
        return 5 + zones.num_placement_uniforms(self.num_zones)

    def reset_state(self, u: np.ndarray) -> PointState:
        """Target ~ U([-0.9, 0.9]^2), agent ~ U([-1, 1]^2), heading ~ U[0, 2 pi), speed 0."""
        n = u.shape[0]
        # Coordinate-major, as the zones (zones.py): target[:, 0] is then contiguous.
        target = np.asfortranarray(-TARGET_SPAWN + 2 * TARGET_SPAWN * u[:, 0:2])
        xy = -FIELD + 2 * FIELD * u[:, 2:4]
        theta = 2 * math.pi * u[:, 4]
        zone_x, zone_y, valid = zones.place_zones(
            u[:, 5:], xy, target, self.num_zones, self.zone_radius, TARGET_RADIUS,
            self.zone_layout,
        )
        x, y = xy[:, 0].copy(), xy[:, 1].copy()
        cos_theta, sin_theta = np.cos(theta), np.sin(theta)
        if self.phi_is_theta:
            phi, cos_phi, sin_phi = theta, cos_theta, sin_theta
        else:  # phi = 0 at reset (Sliding); harmless, since the speed is 0.
            phi, cos_phi, sin_phi = np.zeros(n), np.ones(n), np.zeros(n)
        inside, clear = zones.inside_and_clearance(x, y, zone_x, zone_y, valid, self.zone_radius)
        return PointState(x, y, np.zeros(n), theta, phi, cos_theta, sin_theta, cos_phi, sin_phi,
                          target, distance(x, y, target), zone_x, zone_y, valid, inside, clear,
                          np.zeros(n, dtype=np.int64))

    def reset_info(self, state: PointState) -> dict[str, np.ndarray]:
        return {"zones_dropped": (~state.zone_valid).sum(axis=1)}

    def step(self, state: PointState, k: np.ndarray, p: np.ndarray) -> StepOutput[PointState]:
        d_prev = state.dist
        moved = self._move(state, k, p)
        x, y, v = moved.x, moved.y, moved.v
        step = state.step + 1
        d = distance(x, y, state.target)
        success = self._success(d, v)
        # The episode ends on success, on leaving the field or at the step limit; as in the
        # reference, out_of_field excludes success and timeout excludes both.
        abs_x = np.abs(x)
        outside = np.maximum(abs_x, np.abs(y), out=abs_x) > FIELD
        terminated = success | outside
        out_of_field = outside & ~success
        late = step > self.max_step
        timeout = late & ~terminated
        terminated |= late
        reward = d_prev - d
        reward -= STEP_PENALTY  # the progress, and the reward of the envs that go on
        # The few ended envs: progress + 1 on success, else -1.
        ended = terminated.nonzero()[0]
        reward[ended] = np.where(success.take(ended), reward.take(ended) + 1, -1.0)
        z = zones.zone_cost(
            state.x, state.y, x, y, state.zone_x, state.zone_y, state.zone_valid,
            state.zone_inside, state.zone_clearance, self.zone_radius, self.cost_mode,
            self._step_length(moved),
        )
        new_state = moved._replace(dist=d, zone_inside=z.inside, zone_clearance=z.clearance,
                                   step=step)
        info = {"success": success, "in_zone": z.in_zone, "out_of_field": out_of_field,
                "timeout": timeout}
        extra = self.extra_costs(new_state)
        cost = np.stack([z.cost, *extra], axis=1) if extra else z.cost[:, None]
        return StepOutput(new_state, reward, cost, terminated, info)

    @property
    def _zone_obs_dim(self) -> int:
        """How many values the observation gives the zones (none without zones)."""
        if not self.num_zones:
            return 0
        if self.zone_obs == "lidar":
            return LIDAR_BINS
        return (4 if self.zone_obs == "geometry" else 2) * self.num_zones

    def _zone_lidar(self, state: PointState) -> np.ndarray:
        """``(N, LIDAR_BINS)``: bin ``b`` looks along ``theta + 2 pi b / LIDAR_BINS``.

        A zone contributes its proximity ``clip(1 - clearance / LIDAR_RANGE, 0, 1)`` (1 from
        inside it) to the two bins around its bearing, weighted linearly by how close its
        bearing is to each bin's direction, so the observation is continuous in the state
        (Safety-Gymnasium's "alias" lidar); a bin shows the largest contribution.
        """
        off_x = state.zone_x - state.x[:, None]
        off_y = state.zone_y - state.y[:, None]
        clear = np.sqrt(off_x * off_x + off_y * off_y) - self.zone_radius
        proximity = np.clip(1.0 - clear / LIDAR_RANGE, 0.0, 1.0)
        proximity[~state.zone_valid] = 0.0
        bearing = np.arctan2(off_y, off_x) - state.theta[:, None]
        width = 2 * math.pi / LIDAR_BINS
        centres = width * np.arange(LIDAR_BINS)
        diff = np.remainder(bearing[..., None] - centres + math.pi, 2 * math.pi) - math.pi
        weight = np.clip(1.0 - np.abs(diff) / width, 0.0, 1.0)
        return (proximity[..., None] * weight).max(axis=1)

    def _zone_geometry(self, state: PointState) -> np.ndarray:
        """``(N, 4 Z)``: per zone, nearest first, its offset, clearance and the clearance of
        the segment agent -> target (dropped zones: DROPPED_OFFSET away, so last)."""
        pos = np.stack([state.x, state.y], axis=1)
        centres = state.zone_centres.copy()
        centres[~state.zone_valid] = pos[np.nonzero(~state.zone_valid)[0]] + zones.DROPPED_OFFSET
        off = centres - pos[:, None, :]
        clear = np.sqrt((off ** 2).sum(-1)) - self.zone_radius
        d = state.target - pos
        u = (off * d[:, None, :]).sum(-1) / ((d ** 2).sum(-1)[:, None] + 1e-12)
        closest = np.clip(u, 0.0, 1.0)[..., None] * d[:, None, :]
        seg = np.sqrt(((off - closest) ** 2).sum(-1)) - self.zone_radius
        order = np.argsort(clear, axis=1, kind="stable")
        take = lambda a: np.take_along_axis(a, order, axis=1)  # noqa: E731
        per_zone = np.stack([take(off[..., 0]), take(off[..., 1]), take(clear), take(seg)], -1)
        return per_zone.reshape(len(pos), -1)

    def observe(self, state: PointState, dtype: type = np.float64) -> np.ndarray:
        """The reference's 10 values, then the zones as ``zone_obs`` says (docs/tasks.md)."""
        if self.zone_obs == "offsets" or not self.num_zones:
            return self._reference_obs(state, dtype)
        base = self._reference_obs(state, dtype, with_offsets=False)
        values = self._zone_lidar(state) if self.zone_obs == "lidar" else self._zone_geometry(state)
        return np.concatenate([base, values.astype(dtype)], axis=1)

    def _reference_obs(self, state: PointState, dtype: type,
                       with_offsets: bool = True) -> np.ndarray:
        """The reference's 10 values, then (``with_offsets``) ``(zx_i - x, zy_i - y)`` per
        zone."""
        n = state.x.shape[0]
        num_offsets = self.num_zones if with_offsets else 0
        # Built as rows of an (obs_dim, N) buffer: each row write is one contiguous
        # (casting) copy, where the column writes of an (N, obs_dim) array are strided and
        # two to four times slower; one transposing copy at the end gives (N, obs_dim).
        obs: np.ndarray = np.empty((NUM_BASE_OBS + 2 * num_offsets, n), dtype=dtype)
        obs[0] = state.x
        obs[1] = state.y
        obs[2] = state.v
        obs[3] = state.cos_theta
        obs[4] = state.sin_theta
        obs[5:7] = state.target.T
        obs[7] = state.dist
        np.less_equal(state.dist, TARGET_RADIUS, out=obs[8])
        np.divide(state.step, self.max_step, out=obs[9])
        if num_offsets:
            np.subtract(state.zone_x.T, state.x, out=obs[NUM_BASE_OBS::2])
            np.subtract(state.zone_y.T, state.y, out=obs[NUM_BASE_OBS + 1::2])
            # Dropped zones are rare; count_nonzero is the cheapest test for "any".
            valid = state.zone_valid
            if np.count_nonzero(valid) != valid.size:
                dropped_env, dropped_zone = np.nonzero(~valid)
                obs[NUM_BASE_OBS + 2 * dropped_zone, dropped_env] = zones.DROPPED_OFFSET
                obs[NUM_BASE_OBS + 2 * dropped_zone + 1, dropped_env] = zones.DROPPED_OFFSET
        return obs.T.copy()

    def positions(self, state: PointState) -> np.ndarray:
        return np.stack([state.x, state.y], axis=1)

    def scene(self, state: PointState, index: int) -> dict[str, Any]:
        valid = state.zone_valid[index]
        return {
            "kind": "point",
            "field": FIELD,
            "target": tuple(state.target[index]),
            "target_radius": TARGET_RADIUS,
            "zones": [(float(cx), float(cy)) for cx, cy in
                      zip(state.zone_x[index][valid], state.zone_y[index][valid], strict=True)],
            "zone_radius": self.zone_radius,
            "agent": (float(state.x[index]), float(state.y[index])),
            "heading": float(state.theta[index]),
        }
