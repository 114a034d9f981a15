"""Scripted reference controllers for Moving, Sliding and HardMove.

They read only the observation (agent, target and zone offsets), not hidden state, and give
the reference figures an RL result is compared with (see ``benchmarks/RESULTS.md``).

* :class:`LegController` (Moving, Sliding): drive in straight legs. Each leg starts at rest:
  turn to face the leg's end, accelerate, coast, and brake so the agent stops on the leg's
  end (the stopping distance is simulated exactly). Since the agent only ever accelerates
  along its direction of motion, the same plan works with Sliding's inertia. With
  ``avoid_zones`` the path goes through one detour waypoint beside the first zone that the
  straight path would touch (with a safety margin), stopping there before the final leg;
  with ``planner="graph"`` it is the shortest path through a visibility graph of waypoints
  around every zone (any number of legs), where one waypoint is not enough among many zones.
* :class:`HardMoveController`: switch on every actuator and solve the minimum-norm
  parameters that move the agent straight to the target (or to the detour waypoint first);
  if that needs ``|p_i| > 1`` the move is scaled down and repeated.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from chpo_core.tasks import HardMove, HybridVectorEnv, Moving
from chpo_core.tasks.moving import BRAKE, DT, MAX_ACCELERATION, MAX_TURN
from chpo_core.tasks.point import NUM_BASE_OBS
from chpo_core.tasks.zones import DROPPED_OFFSET

PLANNERS = ("detour", "graph")
"""``"detour"``: at most one waypoint (:func:`plan_waypoints`); ``"graph"``: the shortest
path through a visibility graph (:func:`plan_graph_path`)."""
GRAPH_DIRECTIONS = 12
"""Waypoints per zone in the visibility graph, evenly around it."""
GRAPH_SCALES = (1.15, 1.6)
"""Their distances from the zone centre, in units of radius + margin."""
LEG_COST = 0.15
"""Path-length equivalent of one extra leg (the agent stops, turns and accelerates again)."""
DETOUR_MARGIN = 0.05
"""Clearance kept between the planned path and a zone disk."""
CRUISE_SPEED = 4.0
"""Top speed of a leg (about the time-optimal speed for legs of length ~1)."""


def braking_distance(v: float) -> float:
    """Distance covered while braking from speed ``v`` to 0 (brake first, then move)."""
    total = 0.0
    while v > 0:
        v = 0.0 if v < BRAKE else v - BRAKE
        total += DT * v
    return total


def _zones(obs: np.ndarray, num_zones: int) -> list[tuple[float, float]]:
    x, y = float(obs[0]), float(obs[1])
    out = []
    for i in range(num_zones):
        dx, dy = obs[NUM_BASE_OBS + 2 * i: NUM_BASE_OBS + 2 * i + 2]
        if not (dx == DROPPED_OFFSET and dy == DROPPED_OFFSET):
            out.append((x + float(dx), y + float(dy)))
    return out


def _segment_gap(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[float, np.ndarray]:
    """Distance from point ``c`` to segment ``ab`` and the closest point."""
    ab = b - a
    t = float(np.clip(np.dot(c - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
    closest = a + t * ab
    return float(np.linalg.norm(c - closest)), closest


def _path_clear(a: np.ndarray, b: np.ndarray, centres: np.ndarray, clear: float) -> bool:
    """Whether segment ``ab`` keeps more than ``clear`` from every ``(M, 2)`` centre."""
    if not len(centres):
        return True
    ab = b - a
    t = np.clip((centres - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    gaps = np.linalg.norm(centres - (a + t[:, None] * ab), axis=1)
    return bool(np.all(gaps > clear))


def check_controller_args(task: Any, avoid_zones: bool, planner: str) -> None:
    """Refuse a planner name or a zone observation the controllers cannot use."""
    if planner not in PLANNERS:
        raise ValueError(f"planner must be one of {PLANNERS}, got {planner!r}")
    zone_obs = getattr(task, "zone_obs", "offsets")
    if avoid_zones and task.num_zones and zone_obs != "offsets":
        raise ValueError("the scripted controllers read the zones from the observation's "
                         f"offsets: zone_obs must be 'offsets', got {zone_obs!r}")


def plan_waypoints(
    start: np.ndarray, goal: np.ndarray, zones: list[tuple[float, float]], radius: float
) -> list[np.ndarray]:
    """``[goal]``, or ``[waypoint, goal]`` around the first zone the straight path touches."""
    clear = radius + DETOUR_MARGIN
    centres = [np.asarray(c) for c in zones]
    centre_array = np.asarray(zones, dtype=np.float64).reshape(-1, 2)

    def path_clear(a: np.ndarray, b: np.ndarray) -> bool:
        return _path_clear(a, b, centre_array, clear)

    if path_clear(start, goal):
        return [goal]
    blocking = min(centres, key=lambda c: _segment_gap(start, goal, c)[0]
                   if _segment_gap(start, goal, c)[0] <= clear else math.inf)
    gap, closest = _segment_gap(start, goal, blocking)
    direction = goal - start
    normal = np.array([-direction[1], direction[0]]) / max(float(np.linalg.norm(direction)), 1e-12)
    side = closest - blocking
    preferred = side / gap if gap > 1e-9 else normal
    for sign in (1.0, -1.0):
        for scale in (1.3, 1.8, 2.5):
            waypoint = blocking + sign * preferred * clear * scale
            if np.all(np.abs(waypoint) < 0.95) and path_clear(start, waypoint) and path_clear(
                waypoint, goal
            ):
                return [waypoint, goal]
    return [goal]


def plan_graph_path(
    start: np.ndarray, goal: np.ndarray, zones: list[tuple[float, float]], radius: float
) -> list[np.ndarray]:
    """The waypoints (ending with ``goal``) of the cheapest clear path from ``start``:
    Dijkstra over ``start``, ``goal`` and waypoints around every zone, edges the segments that
    keep ``radius + DETOUR_MARGIN`` from every centre, cost the length plus ``LEG_COST`` a
    leg. Falls back to :func:`plan_waypoints` when no clear path exists (e.g. the start
    itself is too close to a zone)."""
    clear = radius + DETOUR_MARGIN
    centres = np.asarray(zones, dtype=np.float64).reshape(-1, 2)

    def path_clear(a: np.ndarray, b: np.ndarray) -> bool:
        return _path_clear(a, b, centres, clear)

    if path_clear(start, goal):
        return [goal]
    angles = 2 * np.pi * np.arange(GRAPH_DIRECTIONS) / GRAPH_DIRECTIONS
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    candidates = [c + clear * scale * ring for c in centres for scale in GRAPH_SCALES]
    points = np.concatenate(candidates) if candidates else np.zeros((0, 2))
    inside_field = np.all(np.abs(points) < 0.95, axis=1)
    away = np.all(np.linalg.norm(points[:, None] - centres[None], axis=2) > clear, axis=1)
    nodes = [start, *points[inside_field & away], goal]
    goal_index = len(nodes) - 1
    best = {0: 0.0}
    previous: dict[int, int] = {}
    done: set[int] = set()
    while True:
        open_nodes = [(cost, i) for i, cost in best.items() if i not in done]
        if not open_nodes:
            return plan_waypoints(start, goal, zones, radius)
        cost, i = min(open_nodes)
        if i == goal_index:
            break
        done.add(i)
        for j in range(1, len(nodes)):
            if j in done:
                continue
            step = cost + float(np.linalg.norm(nodes[j] - nodes[i])) + LEG_COST
            if step < best.get(j, math.inf) and path_clear(nodes[i], nodes[j]):
                best[j], previous[j] = step, i
    path = [goal_index]
    while path[-1] != 0:
        path.append(previous[path[-1]])
    return [nodes[i] for i in reversed(path[:-1])]


def plan(start: np.ndarray, goal: np.ndarray, zones: list[tuple[float, float]], radius: float,
         planner: str) -> list[np.ndarray]:
    """The legs ``planner`` (checked by :func:`check_controller_args`) plans."""
    return (plan_graph_path if planner == "graph" else plan_waypoints)(start, goal, zones, radius)


class LegController:
    """Stateful scripted driver for one Moving/Sliding env (see the module docstring)."""

    def __init__(self, task: Moving, avoid_zones: bool = True, planner: str = "detour"):
        check_controller_args(task, avoid_zones, planner)
        self.task = task
        self.avoid_zones = avoid_zones
        self.planner = planner
        self.legs: list[np.ndarray] = []

    def reset(self, obs: np.ndarray) -> None:
        start = obs[:2].astype(np.float64)
        goal = obs[5:7].astype(np.float64)
        zones = _zones(obs, self.task.num_zones) if self.avoid_zones else []
        self.legs = plan(start, goal, zones, self.task.zone_radius, self.planner)

    def act(self, obs: np.ndarray) -> tuple[int, np.ndarray]:
        pos = obs[:2].astype(np.float64)
        v = float(obs[2])
        heading = math.atan2(float(obs[4]), float(obs[3]))
        if len(self.legs) > 1 and v == 0 and np.linalg.norm(self.legs[0] - pos) < 0.05:
            self.legs.pop(0)  # waypoint reached and stopped: start the final leg
        goal = self.legs[0]
        delta = goal - pos
        remaining = float(np.linalg.norm(delta))
        if v == 0:
            error = math.atan2(delta[1], delta[0]) - heading
            error = (error + math.pi) % (2 * math.pi) - math.pi
            if abs(error) > 1e-3 and remaining > 0.02:
                return 1, np.array([0.0, float(np.clip(error / MAX_TURN, -1.0, 1.0))])
        # Distance still to go along the direction of motion.
        along = float(np.dot(delta, [math.cos(heading), math.sin(heading)]))
        if braking_distance(v) >= along - DT * v / 2:
            return 2, np.zeros(2)
        step_up = min(MAX_ACCELERATION, CRUISE_SPEED - v)
        if step_up > 0:
            # Largest acceleration whose stopping distance still fits in what is left.
            for a in (step_up, step_up / 2, step_up / 4):
                if DT * (v + a) + braking_distance(v + a) <= along:
                    return 0, np.array([2 * a / MAX_ACCELERATION - 1, 0.0])
        return 1, np.zeros(2)  # coast: a zero turn


class HardMoveController:
    """Scripted one-shot mover for HardMove (see the module docstring)."""

    def __init__(self, task: HardMove, avoid_zones: bool = True, planner: str = "detour"):
        check_controller_args(task, avoid_zones, planner)
        self.task = task
        self.avoid_zones = avoid_zones
        self.planner = planner
        n = task.num_actuators
        angles = 2 * np.pi * np.arange(n) / n
        self.directions = np.stack([np.cos(angles), np.sin(angles)])  # (2, n)
        self.pinv = np.linalg.pinv(self.directions)  # (n, 2), minimum-norm solution
        self.legs: list[np.ndarray] = []

    def reset(self, obs: np.ndarray) -> None:
        start = obs[:2].astype(np.float64)
        goal = obs[5:7].astype(np.float64)
        zones = _zones(obs, self.task.num_zones) if self.avoid_zones else []
        self.legs = plan(start, goal, zones, self.task.zone_radius, self.planner)

    def act(self, obs: np.ndarray) -> tuple[int, np.ndarray]:
        pos = obs[:2].astype(np.float64)
        if len(self.legs) > 1 and np.linalg.norm(self.legs[0] - pos) < 0.02:
            self.legs.pop(0)
        p = self.pinv @ (self.legs[0] - pos)
        largest = float(np.abs(p).max())
        if largest > 1.0:
            p = p / largest
        return 2**self.task.num_actuators - 1, p


def scripted_policy(task: Any, avoid_zones: bool = True,  # type: ignore[no-untyped-def]
                    planner: str = "detour"):
    """A batch policy (for :func:`chpo_core.rollout.run_episodes`) driving each env's controller.

    A controller is (re)planned whenever its env shows a fresh episode (``step/max == 0``).
    """
    check_controller_args(task, avoid_zones, planner)  # now, not at the first episode
    make = HardMoveController if isinstance(task, HardMove) else LegController
    controllers: dict[int, Any] = {}

    def act(obs: np.ndarray, env: HybridVectorEnv[Any], index: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
        n = obs.shape[0]
        ks = np.zeros(n, dtype=np.int64)
        ps = np.zeros((n, env.spec.num_params))
        for row, i in enumerate(index.tolist()):
            if i not in controllers:
                controllers[i] = make(task, avoid_zones, planner)
            if obs[row, 9] == 0:
                controllers[i].reset(obs[row])
            ks[row], ps[row] = controllers[i].act(obs[row])
        return ks, ps

    return act
