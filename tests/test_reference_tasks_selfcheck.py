"""Self-checks of tests/reference_tasks.py (only that file; numpy only for brute force)."""

import math
import os
import random
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
import reference_tasks as rt
from reference_tasks import RefHardMove, RefMoving, RefParking, RefSliding

NO_ZONES = [None, None, None, None]


# ---------------------------------------------------------------- Moving / Sliding

def test_accel_mapping_and_six_brakes():
    env = RefMoving(num_zones=0)
    env.set_state(0.0, 0.0, 0.0, 0.5, 0.5, [])
    env.step(0, [1.0, 0.0])
    assert env.v == 0.5
    env.step(0, [-1.0, 0.0])  # a = 0
    assert env.v == 0.5
    env.step(0, [0.0, 0.0])  # a = 0.25
    assert env.v == 0.75
    env.set_state(0.0, 0.0, 0.0, 0.5, 0.5, [], v=0.5)
    n = 0
    while env.v != 0.0:
        env.step(2, [0.0, 0.0])
        n += 1
    assert n == 6


def test_turn_wraps_and_moves_along_new_heading():
    env = RefMoving(num_zones=0)
    env.set_state(0.0, 0.0, 3 * math.pi / 2, 0.5, 0.5, [], v=0.2)
    env.step(1, [0.0, 1.0])  # +pi/2 -> 2pi -> 0
    assert env.theta == (3 * math.pi / 2 + math.pi / 2) % (2 * math.pi)
    assert 0.0 <= env.theta < 2 * math.pi
    assert env.x == 0.0 + 0.005 * 0.2 * math.cos(env.theta)


def test_clipping_and_validation():
    env = RefMoving(num_zones=0)
    env.set_state(0.0, 0.0, 0.0, 0.5, 0.5, [])
    env.step(0, [5.0, 0.0])
    assert env.v == 0.5
    for bad_p in ([math.nan, 0.0], [0.0, math.inf], [0.0]):
        with pytest.raises(ValueError, match="p"):
            env.step(0, bad_p)
    for bad_k in (-1, 3, 1.5, True):
        with pytest.raises(ValueError, match="k"):
            env.step(bad_k, [0.0, 0.0])


def test_moving_success_out_of_field_timeout():
    env = RefMoving(num_zones=0)
    env.set_state(0.5, 0.5, 0.0, 0.52, 0.5, [], v=0.05)
    d_prev = env.distance()
    obs, r, c, term, info = env.step(2, [0.0, 0.0])
    assert info["success"] and term and env.v == 0
    assert r == d_prev - env.distance() - 0.001 + 1
    assert obs[8] == 1.0 and obs[9] == 1 / 200 and len(obs) == 10
    # moving (v > 0) inside the target is not a success
    env.set_state(0.5, 0.5, 0.0, 0.52, 0.5, [], v=0.0)
    _, _, _, term, info = env.step(0, [1.0, 0.0])
    assert not info["success"] and not term
    # out of field
    env.set_state(0.999, 0.0, 0.0, 0.0, 0.0, [], v=1.0)
    _, r, _, term, info = env.step(0, [1.0, 0.0])
    assert r == -1.0 and term and info["out_of_field"]
    # timeout: step 200 -> 201 > 200
    env.set_state(0.0, 0.0, 0.0, 0.5, 0.5, [], step=199)
    _, r, _, term, _ = env.step(2, [0.0, 0.0])
    assert not term
    _, r, _, term, info = env.step(2, [0.0, 0.0])
    assert term and r == -1.0 and info["timeout"]


def test_distance_square_modes():
    env = RefMoving(num_zones=0)
    env.set_state(0.1234567, -0.7654321, 0.0, 0.3, 0.2, [])
    dx, dy = 0.1234567 - 0.3, -0.7654321 - 0.2
    assert env.distance() == math.sqrt(dx ** 2 + dy ** 2)
    rt.SQUARE_MODE = "mul"
    try:
        assert env.distance() == math.sqrt(dx * dx + dy * dy)
    finally:
        rt.SQUARE_MODE = "pow"


def test_sliding_inertia():
    env = RefSliding(num_zones=0)
    env.set_state(0.0, 0.0, 0.0, 0.5, 0.5, [])
    env.step(0, [1.0, 0.0])
    assert env.v == 0.5 and env.phi == 0.0
    env.step(1, [0.0, 1.0])  # turn to pi/2, keep sliding along phi = 0
    assert env.theta == math.pi / 2 and env.phi == 0.0
    y_before = env.y
    env.step(1, [0.0, 0.0])
    assert env.y == y_before  # moving along x only
    env.step(0, [1.0, 0.0])  # add 0.5 at pi/2 to 0.5 at 0 -> speed 0.5*sqrt2 at pi/4
    assert env.v == pytest.approx(0.5 * math.sqrt(2))
    assert env.phi == pytest.approx(math.pi / 4)
    for _ in range(8):
        env.step(2, [0.0, 0.0])
    assert env.v == 0 and env.phi == env.theta


# ---------------------------------------------------------------- HardMove

def test_hardmove_bits_and_mask():
    env = RefHardMove(num_actuators=4, num_zones=0)
    assert env.K == 16 and env.P == 4
    assert env.bits(12) == [1, 1, 0, 0]
    assert env.param_mask[12] == [True, True, False, False]
    assert env.param_mask[1] == [False, False, False, True]
    env.set_state(0.0, 0.0, 1.0, 0.5, 0.5, [])
    obs, r, c, term, info = env.step(12, [0.1, 0.2, 0.3, 0.4])
    assert env.x == pytest.approx(0.1) and env.y == pytest.approx(0.2)
    assert env.theta == math.atan2(env.y, env.x) and obs[2] == 0.0
    env.set_state(0.0, 0.0, 1.0, 0.5, 0.5, [])
    env.step(1, [0.9, 0.9, 0.9, 0.4])  # actuator 3 points at 3pi/2
    assert env.x == pytest.approx(0.0, abs=1e-15) and env.y == pytest.approx(-0.4)
    for n in (6, 8, 10):
        e = RefHardMove(num_actuators=n, num_zones=0)
        assert 2 ** n == e.K and len(e.param_mask) == 2 ** n
        assert e.param_mask[2 ** (n - 1)] == [True] + [False] * (n - 1)


def test_hardmove_origin_and_success_without_stop():
    env = RefHardMove(num_zones=0)
    env.set_state(0.1, 0.0, 0.0, -0.5, -0.5, [])
    obs, *_ = env.step(8, [-0.1, 0.0, 0.0, 0.0])  # actuator 0 only -> origin
    assert env.theta == 0.0 and obs[3] == 1.0
    env.set_state(0.0, 0.0, 0.0, 0.5, 0.0, [])
    _, r, _, term, info = env.step(8, [0.45, 0.0, 0.0, 0.0])
    assert info["success"] and term and r == pytest.approx(0.5 - 0.05 - 0.001 + 1)
    env.set_state(0.0, 0.0, 0.0, 0.5, 0.0, [], step=25)
    _, r, _, term, info = env.step(0, [0.0] * 4)
    assert term and r == -1.0 and info["timeout"]


# ---------------------------------------------------------------- zones

def test_zone_cost_swept_entry_inside():
    env = RefHardMove(num_zones=1, cost_mode="entry")
    env.set_state(-0.5, 0.0, 0.0, 0.8, 0.8, [(0.0, 0.0)])
    obs, r, c, term, info = env.step(8, [1.0, 0.0, 0.0, 0.0])  # jumps across the zone
    assert c == 1.0 and not info["in_zone"]
    assert obs[10] == 0.0 - env.x and obs[11] == 0.0 - env.y
    env.set_state(-0.05, 0.0, 0.0, 0.8, 0.8, [(0.0, 0.0)])  # start inside
    _, _, c, _, info = env.step(8, [0.1, 0.0, 0.0, 0.0])
    assert c == 0.0 and info["in_zone"]
    env2 = RefHardMove(num_zones=1, cost_mode="inside")
    env2.set_state(-0.05, 0.0, 0.0, 0.8, 0.8, [(0.0, 0.0)])
    _, _, c, _, _ = env2.step(8, [0.1, 0.0, 0.0, 0.0])
    assert c == 1.0
    # boundary is closed: ending exactly on the boundary costs
    env.set_state(-0.5, 0.0, 0.0, 0.8, 0.8, [(0.0, 0.0)])
    _, _, c, _, info = env.step(8, [0.4, 0.0, 0.0, 0.0])
    assert env.x == pytest.approx(-0.1) and (c == 1.0) == (abs(env.x) <= 0.1)
    # a miss
    env.set_state(-0.5, 0.2, 0.0, 0.8, 0.8, [(0.0, 0.0)])
    _, _, c, _, _ = env.step(8, [1.0, 0.0, 0.0, 0.0])
    assert c == 0.0


def test_dropped_zone_and_entry_into_second_zone():
    env = RefMoving(num_zones=2, cost_mode="entry")
    env.set_state(0.0, 0.0, 0.0, 0.8, 0.8, [None, (0.5, 0.5)])
    obs = env.obs()
    assert len(obs) == 14 and obs[10:12] == [4.0, 4.0]
    env = RefHardMove(num_zones=2, cost_mode="entry")
    env.set_state(0.0, 0.0, 0.0, 0.8, 0.8, [(0.0, 0.0), (0.5, 0.0)])  # inside A, enters B
    _, _, c, _, _ = env.step(8, [0.5, 0.0, 0.0, 0.0])
    assert c == 1.0


def test_zone_reset_rules():
    rng = random.Random(0)
    for env in (RefMoving(), RefSliding(), RefHardMove()):
        for _ in range(200):
            env.reset(rng)
            assert -0.9 <= env.target_x <= 0.9 and -1 <= env.x <= 1
            for z in env.zones:
                if z is None:
                    continue
                assert math.hypot(z[0] - env.x, z[1] - env.y) >= env.zone_radius + 0.05
                gap = math.hypot(z[0] - env.target_x, z[1] - env.target_y)
                assert gap >= 0.1 + env.zone_radius + 0.05


def test_random_rollouts_run():
    rng = random.Random(1)
    for env in (RefMoving(), RefSliding(), RefHardMove(num_actuators=6)):
        env.reset(rng)
        for _ in range(300):
            k = rng.randrange(env.K)
            p = [rng.uniform(-1, 1) for _ in range(env.P)]
            obs, r, c, term, info = env.step(k, p)
            assert all(math.isfinite(v) for v in obs) and c in (0.0, 1.0)
            if term:
                env.reset(rng)


# ---------------------------------------------------------------- Parking

def test_parking_success_inside_slot():
    env = RefParking()
    env.set_state(0.0, -3.9, -math.pi / 2)  # nose-in, 0.1 m short of centred
    obs, r, c, term, info = env.step(1, [0.0, 0.1 / 3.0, 0.0])
    assert info["success"] and term and not info["collision"]
    assert env.y == pytest.approx(-4.0)
    assert info["D"] == pytest.approx(0.0, abs=1e-12) and info["H"] == pytest.approx(0.0, abs=1e-12)
    assert r == pytest.approx(2 * 0.1 - 0.1 + 20)
    # reverse-in also counts
    env.set_state(0.0, -6.7, math.pi / 2)
    _, _, _, term, info = env.step(1, [0.0, 0.0, 0.0])
    assert info["success"] and term
    # slightly too far sideways: not a success
    env.set_state(0.3, -4.0, -math.pi / 2)
    _, _, _, term, info = env.step(1, [0.0, 0.0, 0.0])
    assert not info["success"]


def test_parking_straight_into_parked_car_stops_short():
    env = RefParking()
    env.set_state(2.6, 1.0, -math.pi / 2)  # above the right parked car, nose down
    obs, r, c, term, info = env.step(1, [0.0, 1.0, 0.0])
    assert info["collision"] and not term
    assert env.y == pytest.approx(0.4)  # front at -3.1, 0.1 m from the car top at -3.2
    assert info["clearance"] == pytest.approx(0.1)
    assert c == pytest.approx(1.0 + 0.5 * (1 - 0.1 / 0.3))
    assert not env.collides(env.x, env.y, env.theta)


def test_parking_wall_and_lot():
    env = RefParking()
    env.set_state(0.0, -1.0, math.pi / 2)  # nose up toward the wall; front at 2.5
    _, _, c, _, info = env.step(1, [0.0, 1.0, 0.0])
    assert info["collision"] and env.y == pytest.approx(-0.1)
    env.set_state(10.0, 0.0, 0.0)  # front at 13.5 after 3 m
    _, r, _, term, info = env.step(1, [0.0, 1.0, 0.0])
    assert info["out_of_lot"] and term and r == -5.0 and not info["collision"]
    env.set_state(0.0, 0.0, 0.0, step=49)
    _, _, _, term, info = env.step(1, [0.0, 0.0, 0.0])
    assert term and info["timeout"]


def test_parking_arcs():
    env = RefParking()
    x, y, th = env.pose_along(0, 1.0, 2.0, 0.0, 3.0)
    assert th == pytest.approx(0.6) and math.hypot(x - 1.0, y - 7.0) == pytest.approx(5.0)
    x, y, th = env.pose_along(2, 1.0, 2.0, 0.0, 3.0)
    assert th == pytest.approx(-0.6) and math.hypot(x - 1.0, y + 3.0) == pytest.approx(5.0)
    x, y, th = env.pose_along(0, 1.0, 2.0, 0.3, -2.0)  # reverse along the left arc
    assert th == pytest.approx(0.3 - 0.4)
    assert env.sample_distances(0.3) == [0.1, 0.2, 0.3]
    s = env.sample_distances(-3.0)
    assert len(s) == 30 and s[-1] == -3.0
    assert env.sample_distances(0.0) == [0.0]


def test_parking_heading_deviation():
    env = RefParking()
    for th, H in ((math.pi / 2, 0.0), (-math.pi / 2, 0.0), (0.0, math.pi / 2),
                  (math.pi, math.pi / 2),
                  (math.pi / 2 + 0.2, 0.2), (math.pi / 2 - 0.2, 0.2), (5 * math.pi / 2, 0.0)):
        assert env.D_H(0.0, 0.0, th)[1] == pytest.approx(H, abs=1e-12)
        assert 0.0 <= env.D_H(0.0, 0.0, th)[1] <= math.pi / 2
    assert env.signed_deviation(math.pi / 2 + 0.2) == pytest.approx(0.2)
    assert env.signed_deviation(math.pi / 2 - 0.2) == pytest.approx(-0.2)


def test_parking_obs_and_rays():
    env = RefParking()
    env.set_state(0.0, 0.0, 0.0)
    obs = env.obs()
    assert len(obs) == 25
    rays = obs[8:24]
    assert rays[4] == pytest.approx(0.35)  # up: wall at 3.5
    assert rays[0] == 1.0  # along +x: lot edge 10.65 away, capped
    assert rays[12] == pytest.approx(0.8)  # down past the slot to the lot edge y = -8
    assert obs[4] == pytest.approx(0.0) and obs[5] == pytest.approx(-0.535)
    env.set_state(2.6, 1.0, -math.pi / 2)
    rays = env.obs()[8:24]
    # centre at (2.6, -0.35); ray j = 0 points along -y: parked car top at -3.2
    assert rays[0] == pytest.approx(0.285)
    assert rays[8] == pytest.approx(0.385)  # ray j = 8 points along +y: wall at 3.5


def _brute_clearance(env, x, y, th, n=4000):
    corners = np.array(env.footprint(x, y, th))
    pts = []
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        t = np.linspace(0, 1, n)[:, None]
        pts.append(a + t * (b - a))
    pts = np.concatenate(pts)
    best = 3.5 - pts[:, 1].max()
    for xmin, xmax, ymin, ymax in env.CARS:
        dx = np.maximum.reduce([xmin - pts[:, 0], np.zeros(len(pts)), pts[:, 0] - xmax])
        dy = np.maximum.reduce([ymin - pts[:, 1], np.zeros(len(pts)), pts[:, 1] - ymax])
        best = min(best, np.sqrt(dx * dx + dy * dy).min())
    return max(best, 0.0)


def test_parking_clearance_matches_brute_force():
    env = RefParking()
    rng = random.Random(3)
    checked = 0
    while checked < 150:
        x, y, th = rng.uniform(-5, 5), rng.uniform(-5, 2), rng.uniform(-math.pi, math.pi)
        cl = env.clearance(x, y, th)
        bf = _brute_clearance(env, x, y, th)
        assert cl == pytest.approx(bf, abs=2e-3)
        assert (cl == 0.0) == env.collides(x, y, th) or bf < 2e-3
        checked += 1


def test_parking_reset_and_rollouts():
    env = RefParking()
    rng = random.Random(5)
    for _ in range(50):
        env.reset(rng)
        assert not env.collides(env.x, env.y, env.theta) and -6 <= env.x <= 6
        dev = min(abs(env.theta), abs(env.theta - math.pi))
        assert dev <= math.radians(15) + 1e-12
        for _ in range(60):
            p = [rng.uniform(-1, 1) for _ in range(3)]
            obs, r, c, term, info = env.step(rng.randrange(3), p)
            assert len(obs) == 25 and all(math.isfinite(v) for v in obs) and math.isfinite(r)
            assert all(0.0 <= v <= 1.0 for v in obs[8:24])
            assert not env.collides(env.x, env.y, env.theta)
            if term:
                break
