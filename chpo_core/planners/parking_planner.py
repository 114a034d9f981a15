"""A scripted, search-based reference planner for Parking.

:class:`ParkingPlanner` is a hybrid-A* search over the task's own primitives. It reads the
**true task state** (the rear-axle pose and step counter), not the observation: it is a
reference controller showing that the task is solvable and giving the figures an RL agent is
compared with, not an agent. It is deterministic (no randomness; ties are broken by
insertion order).

Search: a node is a state; its children are the task's own ``Parking.step`` applied (batched,
on copies of the state) to

* a fixed set of actions: every primitive with ``d in {+-3, +-2, +-1, +-0.5}`` metres;
* goal-directed candidates computed from the node's pose: the straight move that puts the
  footprint centre level with the slot centre; for each arc, the move that turns the car
  exactly onto the slot axis (``theta = +-pi/2``); the straight move after which that arc
  ends exactly on ``x = 0``; and the first half of an S-curve that removes a small lateral
  offset from ``x = 0`` when the car is nearly aligned.

Children that collide or leave the lot are dropped; a child that parks is a goal. The edge
cost is ``1 + COST_WEIGHT * cost`` (one step plus the task's clearance cost), so among short
plans the search prefers ones that keep 0.3 m from the parked cars and the wall. The
heuristic is an inflated step estimate to the nearer of the nose-in and reverse-in goal
poses. Poses are merged on a (0.25 m, 0.25 m, 5 deg) grid. If the search hits its expansion
limit it returns the path to the node closest to a goal and replans from there.

Figures, ``evaluate_planner(num_episodes=200, seed=0)`` (about 60 s of CPU, ~0.3 s per
plan): success rate 1.00, return 35.13 +- 2.43, episodic cost 0.0002 +- 0.0017 (no
collision; the little cost left is from steps passing within 0.3 m of a barrier), 5.75 steps
per episode. With ``COST_WEIGHT = 5`` it plans slightly shorter paths that graze barriers more
(cost 0.043 +- 0.089, 5.54 steps, same success rate).
"""

from __future__ import annotations

import heapq
import math
from typing import Any

import numpy as np

from chpo_core.tasks import HybridVectorEnv
from chpo_core.tasks.parking import (
    CENTRE_OFFSET,
    KAPPA,
    MAX_DISTANCE,
    SLOT_CENTRE,
    Parking,
    ParkingState,
)

COST_WEIGHT = 100.0
"""Weight of the task's per-step cost in the search's edge cost (a step costs 1)."""
HEURISTIC_WEIGHT = 1.5
"""Inflation of the heuristic (weighted A*: faster, plans at most this factor too long)."""
GRID = (0.25, 0.25, math.radians(5.0))
"""Cells (x, y, theta) in which the search keeps only the first node reached."""
BATCH = 32
"""Nodes expanded together (one batched task step for all their children)."""
MAX_EXPANSIONS = 6000
FIXED_DISTANCES = (3.0, -3.0, 2.0, -2.0, 1.0, -1.0, 0.5, -0.5)
GOALS = ((0.0, SLOT_CENTRE[1] + CENTRE_OFFSET, -0.5 * math.pi),   # nose-in
         (0.0, SLOT_CENTRE[1] - CENTRE_OFFSET, 0.5 * math.pi))    # reverse-in
"""Rear-axle goal poses with the footprint centred in the slot."""

Action = tuple[int, np.ndarray]


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.remainder(a + math.pi, 2 * math.pi) - math.pi


class ParkingPlanner:
    """Hybrid-A* planner over the task's primitives (reads the true state; see module doc).

    ``plan(state, index=0)`` returns a list of actions ``(k, p)`` for env ``index`` of a
    :class:`ParkingState`; ``act(state)`` returns ``(k (N,), p (N, 3))`` for a batch, keeping
    one plan per env and replanning whenever an env's state is not the one its plan predicted
    (a new episode, or a plan that ran out).
    """

    def __init__(self, task: Parking | None = None, max_expansions: int = MAX_EXPANSIONS):
        self.task = task if task is not None else Parking()
        self.max_expansions = max_expansions
        self._plans: dict[int, list[tuple[Action, tuple[float, float, float, int]]]] = {}

    # -- candidate actions --------------------------------------------------------------------
    def _candidates(self, x: np.ndarray, y: np.ndarray, th: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Signed distances ``(B, A)`` and primitives ``(A,)`` to try from ``B`` poses."""
        b = x.shape[0]
        ks, ds = [], []
        for k in (0, 1, 2):
            for d in FIXED_DISTANCES:
                ks.append(k)
                ds.append(np.full(b, d))
        c, s = np.cos(th), np.sin(th)
        cx, cy = x + CENTRE_OFFSET * c, y + CENTRE_OFFSET * s
        # Straight: bring the footprint centre level with the slot centre along the heading.
        ks.append(1)
        ds.append((SLOT_CENTRE[0] - cx) * c + (SLOT_CENTRE[1] - cy) * s)
        for k, kappa in ((0, KAPPA), (2, -KAPPA)):
            for target in (0.5 * math.pi, -0.5 * math.pi):
                turn = _wrap(target - th)
                # Arc onto the slot axis.
                ks.append(k)
                ds.append(turn / kappa)
                # Straight, so that this arc then ends on x = 0.
                shift = (math.sin(target) - s) / kappa
                with np.errstate(divide="ignore", invalid="ignore"):
                    d_s = np.where(np.abs(c) > 0.2, (-x - shift) / c, 0.0)
                ks.append(1)
                ds.append(d_s)
            # First half of an S-curve removing the lateral offset x (when nearly aligned).
            e = np.minimum(np.abs(x), 2.0 / KAPPA)
            a = np.arccos(1.0 - e * KAPPA / 2.0)
            for sign in (1.0, -1.0):
                ks.append(k)
                ds.append(sign * a / KAPPA)
        d = np.clip(np.stack(ds, axis=1), -MAX_DISTANCE, MAX_DISTANCE)
        return d, np.asarray(ks, dtype=np.int64)

    def _heuristic(self, x: np.ndarray, y: np.ndarray, th: np.ndarray) -> np.ndarray:
        best = np.full(x.shape, np.inf)
        for gx, gy, gth in GOALS:
            dx, dy = x - gx, y - gy
            h = np.sqrt(dx * dx + dy * dy) / MAX_DISTANCE
            h = h + np.abs(_wrap(th - gth)) / (KAPPA * MAX_DISTANCE)
            best = np.minimum(best, h)
        return HEURISTIC_WEIGHT * best

    @staticmethod
    def _cell(x: float, y: float, th: float) -> tuple[int, int, int]:
        return (math.floor(x / GRID[0]), math.floor(y / GRID[1]),
                math.floor((th % (2 * math.pi)) / GRID[2]))

    # -- search -------------------------------------------------------------------------------
    def plan(self, state: ParkingState, index: int = 0) -> list[Action]:
        """Actions that park env ``index`` (or approach it, if the search gives up)."""
        return [a for a, _ in self._search(state, index)]

    def _search(self, state: ParkingState, index: int
                ) -> list[tuple[Action, tuple[float, float, float, int]]]:
        task = self.task
        root = (float(state.x[index]), float(state.y[index]), float(state.theta[index]),
                int(state.step[index]))
        budget = task.spec.max_steps - root[3]
        # Node arrays (lists): pose, step, g, parent, action.
        poses = [root]
        parent = [-1]
        action: list[Action | None] = [None]
        gs = [0.0]
        heap: list[tuple[float, int, int]] = []
        counter = 0
        h0 = float(self._heuristic(np.array([root[0]]), np.array([root[1]]),
                                   np.array([root[2]]))[0])
        heapq.heappush(heap, (h0, counter, 0))
        closed = {self._cell(*root[:3])}
        best_node, best_h = 0, h0
        goal = -1
        expansions = 0
        while heap and expansions < self.max_expansions:
            batch: list[int] = []
            while heap and len(batch) < BATCH:
                f, _, node = heapq.heappop(heap)
                if node < 0:  # a goal entry: -(node index) - 1
                    goal = -node - 1
                    break
                if poses[node][3] - root[3] < budget:
                    batch.append(node)
            if goal >= 0:
                break
            if not batch:
                continue
            expansions += len(batch)
            bx = np.array([poses[i][0] for i in batch])
            by = np.array([poses[i][1] for i in batch])
            bt = np.array([poses[i][2] for i in batch])
            bs = np.array([poses[i][3] for i in batch], dtype=np.int64)
            d, ks = self._candidates(bx, by, bt)
            nb, na = d.shape
            kk = np.tile(ks, nb)
            p = np.zeros((nb * na, 3))
            p[np.arange(nb * na), kk] = d.reshape(-1) / MAX_DISTANCE
            p = np.clip(p, -1.0, 1.0)
            parent_state = ParkingState(np.repeat(bx, na), np.repeat(by, na),
                                        np.repeat(bt, na), np.repeat(bs, na))
            out = task.step(parent_state, kk, p)
            ns = out.state
            ok = ~out.info["collision"] & ~out.info["out_of_lot"] & (out.info["distance"] != 0)
            success = out.info["success"]
            hs = self._heuristic(ns.x, ns.y, ns.theta)
            edge = 1.0 + COST_WEIGHT * out.cost[:, 0]
            for j in np.flatnonzero(ok):
                par = batch[j // na]
                pose = (float(ns.x[j]), float(ns.y[j]), float(ns.theta[j]), int(ns.step[j]))
                g = gs[par] + float(edge[j])
                if success[j]:
                    poses.append(pose)
                    parent.append(par)
                    action.append((int(kk[j]), p[j].copy()))
                    gs.append(g)
                    counter += 1
                    heapq.heappush(heap, (g, counter, -(len(poses) - 1) - 1))
                    continue
                cell = self._cell(*pose[:3])
                if cell in closed:
                    continue
                closed.add(cell)
                poses.append(pose)
                parent.append(par)
                action.append((int(kk[j]), p[j].copy()))
                gs.append(g)
                counter += 1
                h = float(hs[j])
                heapq.heappush(heap, (g + h, counter, len(poses) - 1))
                if h < best_h:
                    best_node, best_h = len(poses) - 1, h
        end = goal if goal >= 0 else best_node
        path: list[tuple[Action, tuple[float, float, float, int]]] = []
        while end > 0:
            act = action[end]
            assert act is not None
            path.append((act, poses[end]))
            end = parent[end]
        path.reverse()
        return path

    # -- acting -------------------------------------------------------------------------------
    def act(self, state: ParkingState, env_ids: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Batched actions ``(k (N,), p (N, 3))`` from the per-env plans (replanning as needed).

        ``env_ids`` (default ``range(N)``) names the env of each row, under which its plan is
        kept (so a subset of a batch can be passed).
        """
        n = state.x.shape[0]
        ids = range(n) if env_ids is None else [int(i) for i in env_ids]
        ks = np.empty(n, dtype=np.int64)
        ps = np.empty((n, 3))
        for i, env_id in enumerate(ids):
            current = (float(state.x[i]), float(state.y[i]), float(state.theta[i]),
                       int(state.step[i]))
            queue = self._plans.get(env_id)
            if not queue or queue[0][1] != current:
                steps = self._search(state, i)
                # Each entry holds the action and the state it is to be taken from.
                queue = []
                prev = current
                for act, pose in steps:
                    queue.append((act, prev))
                    prev = pose
                if not queue:
                    queue = [((1, np.zeros(3)), current)]
            (k, p), _ = queue.pop(0)
            self._plans[env_id] = queue
            ks[i], ps[i] = k, p
        return ks, ps

    def reset(self) -> None:
        """Forget every cached plan."""
        self._plans.clear()


def evaluate_planner(num_episodes: int = 200, seed: int = 0,
                     planner: ParkingPlanner | None = None) -> dict[str, Any]:
    """Run ``num_episodes`` episodes (env ``i`` seeded ``seed + i``) through HybridVectorEnv.

    Returns ``success_rate``, ``return_mean``/``return_std``, ``cost_mean``/``cost_std``
    (undiscounted episodic cost), ``steps_mean``, ``collision_rate`` (episodes with a
    collision) and ``num_episodes``.
    """
    task = planner.task if planner is not None else Parking()
    planner = planner if planner is not None else ParkingPlanner(task)
    env = HybridVectorEnv(task, num_envs=num_episodes, autoreset=False)
    env.reset(seed=seed)
    active = np.ones(num_episodes, dtype=bool)
    ret = np.zeros(num_episodes)
    cost = np.zeros(num_episodes)
    steps = np.zeros(num_episodes, dtype=np.int64)
    success = np.zeros(num_episodes, dtype=bool)
    collided = np.zeros(num_episodes, dtype=bool)
    spec = task.spec
    while active.any():
        assert env.state is not None
        k = np.full(num_episodes, spec.fallback_discrete, dtype=np.int64)
        p = np.zeros((num_episodes, spec.num_params))
        idx = np.flatnonzero(active)
        sub = ParkingState(*(f[idx] for f in env.state))
        k[idx], p[idx] = planner.act(sub, idx)
        out = env.step(k, p)
        ret[active] += out.reward[active]
        cost[active] += out.cost[active, 0]
        steps[active] += 1
        success[active] |= out.info["success"][active]
        collided[active] |= out.info["collision"][active]
        active &= ~out.terminated
    return {
        "num_episodes": num_episodes,
        "success_rate": float(success.mean()),
        "return_mean": float(ret.mean()), "return_std": float(ret.std()),
        "cost_mean": float(cost.mean()), "cost_std": float(cost.std()),
        "steps_mean": float(steps.mean()),
        "collision_rate": float(collided.mean()),
    }

