"""The scripted avoiding controllers the calibration compares learned policies with."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

from chpo_core.planners import controller_policy
from chpo_core.planners.point_controllers import (
    DETOUR_MARGIN,
    _segment_gap,
    plan_graph_path,
    plan_waypoints,
)
from chpo_core.rollout import run_episodes
from chpo_core.tasks import make_task

RADIUS = 0.07


def _clear_path(start, path, zones):
    legs = [np.asarray(start), *path]
    return min(_segment_gap(a, b, np.asarray(c))[0]
               for a, b in pairwise(legs) for c in zones)


def test_graph_path_is_straight_when_the_segment_is_clear():
    start, goal = np.array([-0.5, 0.0]), np.array([0.5, 0.0])
    assert [p.tolist() for p in plan_graph_path(start, goal, [(0.0, 0.5)], RADIUS)] == [[0.5, 0.0]]


def test_graph_path_clears_a_wall_that_one_waypoint_cannot():
    # A wall of touching zones across the straight path, open only far to one side: the
    # one-waypoint detour gives up (straight through), the graph goes round the wall's end.
    start, goal = np.array([-0.6, 0.0]), np.array([0.6, 0.0])
    wall = [(0.0, y) for y in np.arange(-0.84, 0.45, 0.12)]
    detour = plan_waypoints(start, goal, wall, RADIUS)
    assert _clear_path(start, detour, wall) < RADIUS  # through a zone
    path = plan_graph_path(start, goal, wall, RADIUS)
    assert len(path) >= 2 and np.allclose(path[-1], goal)
    assert _clear_path(start, path, wall) > RADIUS + DETOUR_MARGIN - 1e-9


def test_graph_path_falls_back_when_the_start_is_boxed_in():
    start, goal = np.array([0.0, 0.0]), np.array([0.6, 0.0])
    ring = [(0.13 * np.cos(a), 0.13 * np.sin(a)) for a in np.linspace(0, 2 * np.pi, 9)[:-1]]
    assert [p.tolist() for p in plan_graph_path(start, goal, ring, RADIUS)] == [
        p.tolist() for p in plan_waypoints(start, goal, ring, RADIUS)]


def test_controller_policy_rejects_an_unknown_planner():
    with pytest.raises(ValueError, match=r"planner must be one of .* got 'astar'"):
        controller_policy(make_task("moving"), planner="astar")


@pytest.mark.parametrize("zone_obs", ["geometry", "lidar"])
def test_controllers_refuse_a_zone_observation_without_offsets(zone_obs):
    # They read the zone centres from the offsets; another layout would be misread.
    task = make_task("moving", zone_obs=zone_obs)
    with pytest.raises(ValueError, match=f"zone_obs must be 'offsets', got '{zone_obs}'"):
        controller_policy(task)
    controller_policy(task, avoid_zones=False)  # the straight line reads no zone


def test_graph_controller_avoids_where_the_detour_pays():
    # Moving with 12 zones: the one-waypoint detour still pays on the episodes where it
    # cannot find a clear waypoint; the graph controller pays less at about the same reward.
    task = make_task("moving", num_zones=12)
    detour = run_episodes(task, controller_policy(task), 40, seed=10_000).summary()
    graph = run_episodes(task, controller_policy(task, planner="graph"), 40,
                         seed=10_000).summary()
    assert graph["cost_mean"] < detour["cost_mean"]
    assert graph["success_rate"] == 1.0
    assert graph["reward_mean"] > 0.97 * detour["reward_mean"]
