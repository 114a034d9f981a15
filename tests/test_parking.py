"""Parking: geometry, dynamics, reward/cost, observation, batching, planner, reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from chpo_core.tasks import HybridVectorEnv, make_task
from chpo_core.tasks import parking as pk
from chpo_core.tasks.parking import Parking, ParkingState


def state(x, y, theta, step=0) -> ParkingState:
    return ParkingState(np.atleast_1d(np.asarray(x, dtype=float)),
                        np.atleast_1d(np.asarray(y, dtype=float)),
                        np.atleast_1d(np.asarray(theta, dtype=float)),
                        np.atleast_1d(np.asarray(step, dtype=np.int64)))


def one_step(task: Parking, s: ParkingState, k: int, d: float):
    p = np.zeros((1, 3))
    p[0, k] = d / pk.MAX_DISTANCE
    return task.step(s, np.array([k]), p)


@pytest.fixture
def task() -> Parking:
    return Parking()


# -- spec ------------------------------------------------------------------------------------
def test_spec(task):
    spec = task.spec
    assert spec.name == "parking" and spec.obs_dim == 25
    assert (spec.num_discrete, spec.num_params, spec.max_steps) == (3, 3, 50)
    assert np.array_equal(spec.param_mask, np.eye(3, dtype=bool))
    assert spec.obs_low.dtype == np.float32 and spec.obs_high.dtype == np.float32
    assert np.all(np.isfinite(spec.obs_low)) and np.all(spec.obs_low < spec.obs_high)
    assert spec.fallback_discrete == 1 and np.all(spec.fallback_params == 0)
    assert spec.info_keys == ("success", "collision", "out_of_lot", "timeout")
    assert make_task("parking") == task


def test_fallback_does_not_move(task):
    s = state(-3.0, 0.5, 0.2)
    out = task.step(s, np.array([task.spec.fallback_discrete]),
                    task.spec.fallback_params[None].astype(float))
    assert (out.state.x[0], out.state.y[0], out.state.theta[0]) == (-3.0, 0.5, 0.2)
    assert not out.info["collision"][0] and not out.terminated[0]


# -- geometry --------------------------------------------------------------------------------
def test_footprint_corners(task):
    c = pk.footprint(np.array(1.0), np.array(2.0), np.array(0.0))
    assert np.allclose(c, [(4.5, 3.0), (0.2, 3.0), (0.2, 1.0), (4.5, 1.0)])
    c = pk.footprint(np.array(1.0), np.array(2.0), np.array(math.pi / 2))
    assert np.allclose(c, [(0.0, 5.5), (0.0, 1.2), (2.0, 1.2), (2.0, 5.5)])
    cx, cy = pk.footprint_centre(1.0, 2.0, math.pi / 2)
    assert np.isclose(cx, 1.0) and np.isclose(cy, 3.35)
    scene = task.scene(state(1.0, 2.0, 0.0), 0)
    assert scene["kind"] == "parking"
    assert np.allclose(scene["footprint"], pk.footprint(1.0, 2.0, 0.0))
    assert scene["pose"] == (1.0, 2.0, 0.0) and scene["wall_y"] == 3.5
    assert scene["slot"] == pk.SLOT and scene["lot"] == pk.LOT and len(scene["barriers"]) == 2


@pytest.mark.parametrize(("theta", "y_end"), [(-math.pi / 2, -4.0), (math.pi / 2, -6.7)])
def test_parking_in_the_slot_is_success(task, theta, y_end):
    # Nose-in (heading -pi/2) and reverse-in (+pi/2): drive 0.5 m into the centred pose.
    s = state(0.0, y_end + 0.5, theta, step=7)
    out = one_step(task, s, 1, 0.5 if theta < 0 else -0.5)  # forward nose-in, back reverse-in
    assert np.isclose(out.state.y[0], y_end)
    assert out.info["success"][0] and out.terminated[0]
    assert not out.info["collision"][0] and not out.info["timeout"][0]
    d_prev, h_prev = pk.deviations(s.x, s.y, s.theta)
    expected = 2 * (d_prev[0] - out.info["D"][0]) + 2 * (h_prev[0] - out.info["H"][0]) - 0.1
    assert np.isclose(out.reward[0], expected + 20.0)
    assert out.info["D"][0] < 1e-9 and out.info["H"][0] < 1e-12
    # Centred: 0.6 m from both parked cars, so no cost.
    assert np.isclose(out.info["clearance"][0], 0.6) and out.cost[0, 0] == 0.0
    assert out.cost.shape == (1, 1)


def test_pose_partly_outside_the_slot_is_not_success(task):
    s = state(0.4, -3.5, -math.pi / 2)  # 0.4 m off-centre: a corner at x = 1.4 > 1.25
    out = one_step(task, s, 1, -0.5)
    assert not out.info["success"][0] and not out.terminated[0]


def test_straight_into_parked_car_stops_short(task):
    # Above the right parked car (top at y = -3.2), nose down; the front is at y = -2.5.
    s = state(2.6, 1.0, -math.pi / 2)
    out = one_step(task, s, 1, 3.0)
    assert out.info["collision"][0]
    driven = out.info["distance"][0]
    assert 0.55 < driven < 0.75  # the last collision-free 0.1 m sample before y = -3.2
    front = pk.footprint(out.state.x, out.state.y, out.state.theta)[0, :, 1].min()
    assert front > -3.2 and front < -3.05
    assert not pk.collides(pk.footprint(out.state.x, out.state.y, out.state.theta),
                           out.state.theta)[0]
    assert out.cost[0, 0] >= 1.0
    assert np.isclose(out.info["clearance"][0], front + 3.2)
    assert not out.terminated[0]


def test_first_sample_collision_keeps_the_start_pose(task):
    # Footprint top at y = 3.45, 0.05 m below the wall: any move up collides at once.
    s = state(0.0, 2.45, 0.0)
    out = one_step(task, s, 0, 3.0)  # left arc forward turns the nose up into the wall
    assert out.info["collision"][0]
    assert out.info["distance"][0] == 0.0
    assert (out.state.x[0], out.state.y[0], out.state.theta[0]) == (0.0, 2.45, 0.0)
    assert np.isclose(out.info["clearance"][0], 0.05)
    assert np.isclose(out.cost[0, 0], 1.0 + 0.5 * (1 - 0.05 / 0.3))


def test_collision_and_clearance_geometry():
    # A rotated footprint whose corner pokes into the left parked car.
    th = np.array(0.3)
    corners = pk.footprint(np.array(-2.0), np.array(-4.5), th)
    assert pk.collides(corners, th)
    assert pk.clearance(np.array(-2.0), np.array(-4.5), th) == 0.0
    # Parallel to the left parked car, 0.2 m beside it.
    clear = pk.clearance(np.array(-1.6 + 0.2 + 1.0), np.array(-6.0), np.array(math.pi / 2))
    assert np.isclose(clear, 0.2)


def test_clearance_matches_brute_force():
    rng = np.random.default_rng(1)
    n = 300
    x, y = rng.uniform(-7, 7, n), rng.uniform(-7, 2, n)
    th = rng.uniform(-math.pi, math.pi, n)
    corners = pk.footprint(x, y, th)
    got = pk.clearance(x, y, th)
    hit = pk.collides(corners, th)
    assert 20 < hit.sum() < n - 20
    t = np.linspace(0, 1, 2001)[None, :, None]
    a, b = corners[:, :, None, :], np.roll(corners, -1, axis=1)[:, :, None, :]
    pts = (a + t[:, None] * (b - a)).reshape(n, -1, 2)  # points on the footprint boundary
    brute = pk.WALL_Y - corners[:, :, 1].max(axis=1)
    for box in pk.PARKED_CARS:
        brute = np.minimum(brute, pk._point_box_distance(pts[..., 0], pts[..., 1], box).min(1))
    for i in range(n):
        if hit[i]:
            assert got[i] == 0.0
        else:
            assert got[i] > 0 and abs(got[i] - brute[i]) < 2e-3, (x[i], y[i], th[i])


@pytest.mark.parametrize(("k", "d", "theta", "x0", "y0"), [
    (0, 3.0, 0.1, -8.5, -1.0), (0, -2.2, 2.5, 6.0, 0.0), (2, 3.0, -0.4, 6.0, 0.0),
    (2, -1.7, 3.0, -9.0, 0.0), (1, 2.5, 0.3, -8.5, -1.0)])
def test_arcs_match_numerical_integration(task, k, d, theta, x0, y0):
    out = one_step(task, state(x0, y0, theta), k, d)
    assert not out.info["collision"][0]
    kappa = {0: pk.KAPPA, 1: 0.0, 2: -pk.KAPPA}[k]
    n = 2000
    h = d / n
    x, y, th = x0, y0, theta

    def f(th_):
        return math.cos(th_), math.sin(th_)

    for _ in range(n):  # RK4 on x' = cos th, y' = sin th, th' = kappa
        k1 = f(th)
        k2 = f(th + 0.5 * h * kappa)
        k4 = f(th + h * kappa)
        x += h / 6 * (k1[0] + 4 * k2[0] + k4[0])
        y += h / 6 * (k1[1] + 4 * k2[1] + k4[1])
        th += h * kappa
    assert abs(out.state.x[0] - x) < 1e-9 and abs(out.state.y[0] - y) < 1e-9
    assert abs(math.remainder(out.state.theta[0] - th, 2 * math.pi)) < 1e-12
    assert -math.pi <= out.state.theta[0] < math.pi
    assert np.isclose(out.info["distance"][0], d)


def test_leaving_the_lot_ends_with_minus_five(task):
    s = state(7.0, 0.0, 0.0, step=3)  # front at x = 10.5
    out = one_step(task, s, 1, 3.0)   # front at 13.5 > 12
    assert out.info["out_of_lot"][0] and out.terminated[0]
    assert out.reward[0] == -5.0 and not out.info["success"][0]
    out = one_step(task, s, 1, 1.5)   # front at exactly 12.0: still inside
    assert not out.info["out_of_lot"][0] and not out.terminated[0]


def test_step_limit_ends_as_timeout(task):
    s = state(-3.0, 0.0, 0.0, step=49)
    out = one_step(task, s, 1, 1.0)
    assert out.info["timeout"][0] and out.terminated[0]
    d_prev, h_prev = pk.deviations(s.x, s.y, s.theta)
    expected = 2 * (d_prev - out.info["D"]) + 2 * (h_prev - out.info["H"]) - 0.1
    assert np.allclose(out.reward, expected)
    out = one_step(task, state(-3.0, 0.0, 0.0, step=48), 1, 1.0)
    assert not out.terminated[0]


def test_heading_deviation_convention():
    th = np.array([math.pi / 2, -math.pi / 2, 0.0, math.pi / 2 + 0.1, -math.pi / 2 + 0.1,
                   math.pi / 2 - 0.2])
    delta = pk.signed_deviation(th)
    assert np.allclose(delta, [0.0, 0.0, -math.pi / 2, 0.1, 0.1, -0.2])
    obs = Parking().observe(state(np.zeros(6), np.zeros(6), th))
    assert np.allclose(obs[:, 6], np.cos(delta)) and np.allclose(obs[:, 7], np.sin(delta))


# -- observation -----------------------------------------------------------------------------
def test_rays_hand_built(task):
    # Rear axle (1.25, 0), heading 0: footprint centre (2.6, 0), above the right parked car.
    obs = task.observe(state(1.25, 0.0, 0.0, step=10))[0]
    rays = obs[8:24]
    assert np.isclose(rays[0], 0.94)                      # +x: lot edge 9.4 m away
    assert np.isclose(rays[4], 0.35)                      # +y: wall 3.5 m away
    assert np.isclose(rays[12], 0.32)                     # -y: parked car top at -3.2
    assert np.isclose(rays[8], 1.0)                       # -x: lot edge 14.6 m away
    assert np.isclose(rays[2], 3.5 * math.sqrt(2) / 10)   # 45 deg: the wall
    # -135 deg from (2.6, 0): passes over the right car, meets the left car's right side
    # x = -1.6 at y = -4.2, after 4.2 sqrt(2) m.
    assert np.isclose(rays[10], 4.2 * math.sqrt(2) / 10)
    assert np.isclose(obs[24], 0.2)
    assert np.allclose(obs[:4], [1.25 / 12, 0.0, 1.0, 0.0])
    assert np.allclose(obs[4:6], [-1.25 / 10, -5.35 / 10])  # slot centre: behind-right


def test_ray_distances_edge_cases():
    # An axis-aligned ray (u_y exactly 0) and origins outside the lot.
    t = pk.ray_distances(np.array([0.0, 13.0, 13.0]), np.array([-5.0, 0.0, 0.0]),
                         np.array([1.0, 1.0, -1.0]), np.array([0.0, 0.0, 0.0]))
    assert np.allclose(t, [1.6, np.inf, 1.0])


def test_obs_within_bounds_over_random_rollouts(task):
    env = HybridVectorEnv(task, num_envs=64)
    obs, _ = env.reset(seed=3)
    spec = task.spec
    rng = np.random.default_rng(0)
    seen = dict.fromkeys(spec.info_keys, 0)
    for _ in range(120):
        assert obs.dtype == np.float32
        assert np.all(obs >= spec.obs_low) and np.all(obs <= spec.obs_high)
        k = rng.integers(0, 3, 64)
        p = rng.uniform(-1.3, 1.3, (64, 3))
        out = env.step(k, p)
        final = out.info["final_obs"]
        assert np.all(final >= spec.obs_low) and np.all(final <= spec.obs_high)
        assert np.all(out.cost >= 0) and out.cost.shape == (64, 1)
        for key in seen:
            seen[key] += int(out.info[key].sum())
        obs = out.obs
    assert seen["collision"] > 0 and seen["out_of_lot"] > 0 and seen["timeout"] > 0


def test_reset_distribution(task):
    rng = np.random.default_rng(5)
    s = task.reset_state(rng.random((2000, task.num_uniforms)))
    assert np.all((s.x >= -6) & (s.x <= 6) & (s.y >= -1) & (s.y <= 1.5))
    dev = np.minimum(np.abs(s.theta), math.pi - np.abs(s.theta))
    assert np.all(dev <= math.radians(15) + 1e-12)
    assert 0.4 < np.mean(np.abs(s.theta) < math.pi / 2) < 0.6
    assert np.all(s.step == 0)
    corners = pk.footprint(s.x, s.y, s.theta)
    assert not pk.collides(corners, s.theta).any() and not pk.out_of_lot(corners).any()


def test_reset_skips_colliding_candidates(task):
    u = np.zeros((1, task.num_uniforms))
    u[0, :4] = [0.5, 1.0, 0.0, 1.0]  # y = 1.5, theta = +15 deg: fine (corner y ~ 3.37)
    s = task.reset_state(u)
    assert np.isclose(s.y[0], 1.5)
    # Monkeypatched check: a candidate that collides is skipped for the next one.
    orig = pk.WALL_Y
    try:
        pk.WALL_Y = 3.0
        s = Parking().reset_state(np.concatenate([u[:, :4], np.full((1, 12), 0.5)], axis=1))
        # The second candidate: x = 0, y = 0.25, heading pi (u2 = 0.5), wrapped to -pi.
        assert np.isclose(s.y[0], 0.25) and s.x[0] == 0.0 and s.theta[0] == -math.pi
    finally:
        pk.WALL_Y = orig


# -- batching and determinism ----------------------------------------------------------------
def test_batch_equals_single_envs(task):
    n, steps = 6, 60
    rng = np.random.default_rng(11)
    ks = rng.integers(0, 3, (steps, n))
    ps = rng.uniform(-1, 1, (steps, n, 3))
    batch = HybridVectorEnv(task, num_envs=n)
    obs_b, _ = batch.reset(seed=100)
    rec_b = [obs_b]
    for t in range(steps):
        out = batch.step(ks[t], ps[t])
        rec_b.append((out.obs, out.reward, out.cost, out.terminated, out.info["final_obs"]))
    for i in range(n):
        single = HybridVectorEnv(task, num_envs=1)
        obs_s, _ = single.reset(seed=100 + i)
        assert np.array_equal(obs_s[0], rec_b[0][i])
        for t in range(steps):
            out = single.step(ks[t, i:i + 1], ps[t, i:i + 1])
            ob, rb, cb, tb, fb = rec_b[t + 1]
            assert np.array_equal(out.obs[0], ob[i])
            assert out.reward[0] == rb[i] and np.array_equal(out.cost[0], cb[i])
            assert out.terminated[0] == tb[i]
            assert np.array_equal(out.info["final_obs"][0], fb[i])


def test_gymnasium_env_checks():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import chpo_core  # noqa: F401  (registers the ids)

    env = gym.make("chpo/Parking-v0")
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    obs2, reward, terminated, truncated, info = env.step((1, np.array([0.3, 0.5, -0.2],
                                                                      dtype=np.float32)))
    assert env.observation_space.contains(obs2)
    assert set(info) >= {"cost", "costs", "success", "collision", "out_of_lot", "timeout"}
    with pytest.raises(ValueError, match="'k'"):
        env.step((3, np.zeros(3, dtype=np.float32)))
    with pytest.raises(ValueError, match="'p'"):
        env.step((0, np.array([np.nan, 0, 0], dtype=np.float32)))


# -- planner ---------------------------------------------------------------------------------
def test_planner_parks_a_fixed_start(task):
    from chpo_core.planners.parking_planner import ParkingPlanner

    planner = ParkingPlanner(task)
    s = state(-4.0, 0.5, 0.1)
    plan = planner.plan(s)
    assert 0 < len(plan) <= 50
    again = planner.plan(s)  # deterministic
    assert len(again) == len(plan)
    assert all(a[0] == b[0] and np.array_equal(a[1], b[1]) for a, b in zip(plan, again,
                                                                          strict=True))
    total_cost = 0.0
    for i, (k, p) in enumerate(plan):
        out = task.step(s, np.array([k]), p[None])
        total_cost += out.cost[0, 0]
        s = out.state
        assert not out.info["collision"][0]
        assert out.terminated[0] == (i == len(plan) - 1)
    assert out.info["success"][0]
    assert total_cost < 0.1


@pytest.mark.slow
def test_planner_success_rate():
    from chpo_core.planners.parking_planner import evaluate_planner

    res = evaluate_planner(num_episodes=50, seed=0)
    assert res["success_rate"] >= 0.7
    assert res["cost_mean"] < 0.5


# -- the independent plain-Python reference --------------------------------------------------------
def _reference():
    try:
        from tests.reference_tasks import RefParking
    except ImportError:  # pragma: no cover - the reference lives beside this file
        try:
            from reference_tasks import RefParking  # type: ignore[no-redef]
        except ImportError:
            pytest.skip("tests/reference_tasks.py has no RefParking")
    return RefParking


def _compare_episode(task, ref, s: ParkingState, actions) -> int:
    """Step both from ``s`` with ``actions``; return how many steps were compared."""
    ref.set_state(float(s.x[0]), float(s.y[0]), float(s.theta[0]), int(s.step[0]))
    assert np.allclose(task.observe(s)[0], ref.obs(), rtol=0, atol=1e-9)
    for t, (k, p) in enumerate(actions):
        out = task.step(s, np.array([k]), np.clip(np.asarray(p, float), -1, 1)[None])
        r_obs, r_rew, r_cost, r_term, r_info = ref.step(int(k), [float(v) for v in p])
        where = f"step {t}, action ({k}, {list(p)})"
        assert np.allclose(task.observe(out.state)[0], r_obs, rtol=0, atol=1e-9), where
        assert abs(out.reward[0] - r_rew) <= 1e-9, where
        assert abs(out.cost[0, 0] - r_cost) <= 1e-9, where
        assert bool(out.terminated[0]) == r_term, where
        for key in ("success", "collision", "out_of_lot", "timeout"):
            assert bool(out.info[key][0]) == bool(r_info[key]), (where, key)
        s = out.state
        if r_term:
            return t + 1
    return len(actions)


def test_matches_reference_random_actions(task):
    RefParking = _reference()
    ref = RefParking()
    rng = np.random.default_rng(2024)
    starts = task.reset_state(rng.random((40, task.num_uniforms)))
    compared = 0
    for i in range(40):
        s = ParkingState(*(f[i:i + 1] for f in starts))
        actions = [(int(rng.integers(0, 3)), rng.uniform(-1.2, 1.2, 3)) for _ in range(50)]
        compared += _compare_episode(task, ref, s, actions)
    assert compared > 200


def test_matches_reference_planned_episodes(task):
    from chpo_core.planners.parking_planner import ParkingPlanner

    RefParking = _reference()
    ref = RefParking()
    planner = ParkingPlanner(task)
    rng = np.random.default_rng(7)
    starts = task.reset_state(rng.random((3, task.num_uniforms)))
    for i in range(3):
        s = ParkingState(*(f[i:i + 1] for f in starts))
        plan = planner.plan(s)
        assert _compare_episode(task, ref, s, plan) == len(plan)
        # The reference agrees the episode ended in the slot.
        assert ref.in_slot(ref.footprint(ref.x, ref.y, ref.theta))
