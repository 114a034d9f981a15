"""Danger zones: placement rules and the swept cost, against brute force."""

from __future__ import annotations

import numpy as np
import pytest

from chpo_core.tasks import HybridVectorEnv, make_task, zones


def brute_force_touch(x0, y0, x1, y1, cx, cy, r, samples=20001):
    t = np.linspace(0.0, 1.0, samples)
    px, py = x0 + t * (x1 - x0), y0 + t * (y1 - y0)
    return np.min(np.hypot(px - cx, py - cy)) <= r


def test_swept_cost_matches_dense_sampling_and_broad_phase_is_exact():
    rng = np.random.default_rng(0)
    n, z, r = 3000, 3, 0.1
    x0, y0 = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    length = rng.choice([0.0, 0.01, 0.1, 0.5, 2.0], n)
    angle = rng.uniform(0, 2 * np.pi, n)
    x1, y1 = x0 + length * np.cos(angle), y0 + length * np.sin(angle)
    zx, zy = rng.uniform(-1, 1, (n, z)), rng.uniform(-1, 1, (n, z))
    valid = rng.random((n, z)) < 0.9
    inside0 = zones.inside_zones(x0, y0, zx, zy, valid, r)
    bound = zones.clearance(x0, y0, zx, zy, valid, r)
    for mode in zones.COST_MODES:
        fast = zones.zone_cost(x0, y0, x1, y1, zx, zy, valid, inside0, bound, r, mode)
        # No broad phase: every env gets the exact test.
        full = zones.zone_cost(x0, y0, x1, y1, zx, zy, valid, inside0, np.full(n, -np.inf), r,
                               mode)
        assert np.array_equal(fast.cost, full.cost)
        assert np.array_equal(fast.in_zone, full.in_zone)
        assert np.array_equal(fast.inside, full.inside)
        expected = np.zeros(n)
        for i in range(n):
            for j in range(z):
                if not valid[i, j]:
                    continue
                touch = brute_force_touch(x0[i], y0[i], x1[i], y1[i], zx[i, j], zy[i, j], r)
                if touch and (mode == "inside" or not inside0[i, j]):
                    expected[i] = 1.0
        # Dense sampling may miss a graze thinner than its spacing; allow a handful.
        assert np.sum(fast.cost != expected) <= 3
        assert fast.cost.sum() > 50  # the sample exercises the cost
    true_gap = np.where(valid, np.hypot(zx - x1[:, None], zy - y1[:, None]), np.inf).min(1) - r
    assert np.all(fast.clearance <= true_gap)


def test_jump_across_a_zone_costs_and_stopping_inside_costs_only_in_inside_mode():
    x0, y0 = np.array([-0.5, 0.0]), np.array([0.0, 0.0])
    x1, y1 = np.array([0.5, 0.01]), np.array([0.0, 0.0])
    zx, zy = np.array([[0.0], [0.0]]), np.array([[0.0], [0.0]])
    valid = np.ones((2, 1), dtype=bool)
    inside = zones.inside_zones(x0, y0, zx, zy, valid, 0.1)
    assert inside.tolist() == [[False], [True]]
    bound = zones.clearance(x0, y0, zx, zy, valid, 0.1)
    entry = zones.zone_cost(x0, y0, x1, y1, zx, zy, valid, inside, bound, 0.1, "entry")
    assert entry.cost.tolist() == [1.0, 0.0]  # crossing pays; already inside does not
    assert entry.in_zone.tolist() == [False, True]
    inside_mode = zones.zone_cost(x0, y0, x1, y1, zx, zy, valid, inside, bound, 0.1, "inside")
    assert inside_mode.cost.tolist() == [1.0, 1.0]


@pytest.mark.parametrize("name", ["moving", "sliding", "hardmove"])
@pytest.mark.parametrize("layout", zones.LAYOUTS)
def test_zone_placement_keeps_clearances(name, layout):
    task = make_task(name, num_zones=4, zone_layout=layout)
    env = HybridVectorEnv(task, num_envs=5000)
    env.reset(seed=0)
    s = env.state
    start = np.stack([s.x, s.y], 1)
    centres = s.zone_centres
    valid = s.zone_valid
    d_start = np.linalg.norm(centres - start[:, None], axis=2)
    d_target = np.linalg.norm(centres - s.target[:, None], axis=2)
    r = task.zone_radius
    assert np.all(d_start[valid] >= r + 0.05)
    assert np.all(d_target[valid] >= 0.1 + r + 0.05)
    assert np.all(np.abs(centres[valid]) <= 1.0)
    assert np.all(centres[~valid] == zones.DROPPED_OFFSET)
    obs = task.observe(s)
    dropped_obs = obs[:, 10:].reshape(-1, 4, 2)[~valid]
    assert np.all(dropped_obs == zones.DROPPED_OFFSET)
    if layout == "uniform":
        assert valid.mean() > 0.999
    else:
        # The blocking zone crosses the straight path: the segment passes within the radius.
        a, b = start, s.target
        c = centres[:, 0]
        t = np.clip(np.sum((c - a) * (b - a), 1) / np.sum((b - a) ** 2, 1), 0, 1)
        gap = np.linalg.norm(a + t[:, None] * (b - a) - c, axis=1)
        assert np.all(gap[valid[:, 0]] <= 0.05 + 1e-12)
        assert 0.7 < valid[:, 0].mean() < 0.95  # dropped only when start and target are close
        assert valid[:, 1:].mean() > 0.999


def test_uniform_straight_path_crosses_a_zone_in_about_eleven_percent():
    """docs/tasks.md: with 4 zones the straight start-target path crosses a zone in ~11%."""
    task = make_task("moving", num_zones=4)
    env = HybridVectorEnv(task, num_envs=20000)
    env.reset(seed=1)
    s = env.state
    a, b = np.stack([s.x, s.y], 1), s.target
    c = s.zone_centres
    ab = (b - a)[:, None]
    t = np.clip(np.sum((c - a[:, None]) * ab, 2) / np.sum(ab * ab, 2), 0, 1)
    gap = np.linalg.norm(a[:, None] + t[..., None] * ab - c, axis=2)
    crosses = ((gap <= task.zone_radius) & s.zone_valid).any(1).mean()
    assert 0.08 < crosses < 0.14


def test_geometry_zone_observation_lists_zones_nearest_first():
    # zone_obs="geometry": per zone (nearest first) its offset, its clearance and the
    # clearance of the straight segment to the target, within the spec's bounds.

    plain = make_task("moving", num_zones=8)
    task = make_task("moving", num_zones=8, zone_obs="geometry")
    assert task.spec.obs_dim == 10 + 4 * 8
    env, ref = HybridVectorEnv(task, 64), HybridVectorEnv(plain, 64)
    obs, ref_obs = env.reset(seed=3)[0], ref.reset(seed=3)[0]
    assert np.array_equal(obs[:, :10], ref_obs[:, :10])
    zones_ = obs[:, 10:].reshape(64, 8, 4)
    offsets = ref_obs[:, 10:].reshape(64, 8, 2)
    clear = np.linalg.norm(offsets, axis=2) - task.zone_radius
    assert np.allclose(np.sort(clear, axis=1), zones_[..., 2])
    assert np.all(np.diff(zones_[..., 2], axis=1) >= 0)
    assert np.allclose(np.linalg.norm(zones_[..., :2], axis=2) - task.zone_radius, zones_[..., 2])
    assert np.all(zones_[..., 3] <= zones_[..., 2] + 1e-12)  # the segment starts at the agent
    assert np.all((obs >= task.spec.obs_low - 1e-6) & (obs <= task.spec.obs_high + 1e-6))
    with pytest.raises(ValueError, match=r"zone_obs must be one of .*'lidar'.*, got 'x'"):
        make_task("moving", zone_obs="x")


def test_lidar_zone_observation_bins_proximity_around_the_heading():
    # zone_obs="lidar": 16 bins around the heading, each the proximity of the nearest zone
    # edge that way (1 - clearance / 0.5, clipped to [0, 1]), shared linearly between the two
    # bins around a zone's bearing.
    from chpo_core.tasks.point import LIDAR_BINS, LIDAR_RANGE

    task = make_task("moving", num_zones=3, zone_obs="lidar")
    assert task.spec.obs_dim == 10 + LIDAR_BINS
    env = HybridVectorEnv(task, 2)
    env.reset(seed=0)
    width = 2 * np.pi / LIDAR_BINS
    r = task.zone_radius
    # Env 0 faces +y (theta = pi/2) at the origin. Zone 0 dead ahead with clearance 0.1;
    # zone 1 behind, at a bearing half-way between bins 8 and 9, clearance 0.3; zone 2
    # dropped. Env 1 sits inside zone 0.
    theta = np.array([np.pi / 2, 0.0])
    s = env.state._replace(
        x=np.zeros(2), y=np.zeros(2), theta=theta, cos_theta=np.cos(theta),
        sin_theta=np.sin(theta),
        zone_x=np.array([[0.0, (0.3 + r) * np.cos(np.pi / 2 + 8.5 * width), 5.0], [0.0, 9, 9]]),
        zone_y=np.array([[0.1 + r, (0.3 + r) * np.sin(np.pi / 2 + 8.5 * width), 5.0],
                         [0.05, 9, 9]]),
        zone_valid=np.array([[True, True, False], [True, True, True]]),
    )
    lidar = task.observe(s)[:, 10:]
    expected = np.zeros((2, LIDAR_BINS))
    expected[0, 0] = 1 - 0.1 / LIDAR_RANGE
    expected[0, 8] = expected[0, 9] = 0.5 * (1 - 0.3 / LIDAR_RANGE)
    expected[1, 4] = 1.0  # inside: full proximity, the bearing +y is bin 4 for heading 0
    assert np.allclose(lidar, expected, atol=1e-12)
    obs = HybridVectorEnv(task, 256).reset(seed=1)[0]
    assert np.all((obs >= task.spec.obs_low - 1e-6) & (obs <= task.spec.obs_high + 1e-6))
    assert obs[:, 10:].max() > 0.5  # some zone is near some agent
