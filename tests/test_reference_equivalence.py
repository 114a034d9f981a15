"""The vectorised cores against the independent plain-Python reference (tests/reference_tasks.py).

Both start from the same state (read off the core after a seeded reset) and take the same
random actions (some parameters out of range, to exercise clipping); observations, rewards,
costs, end flags and success must agree at every step. End flags and costs must be equal.
Observations and rewards agree to 1e-12, not bit for bit: the two are not the same
computation. The core's trigonometry runs numpy's kernels, which numpy picks by CPU (SIMD
dispatch), the reference's runs ``math`` (the C library). ``np.arctan2`` differed from
``math.atan2`` by one ulp on a few percent of inputs on the machine the reference was
written on, and on none of 200 000 on an AVX2 AMD EPYC (numpy 2.4); Sliding and HardMove
take an ``atan2``. Moving's ``np.cos`` / ``np.sin`` agreed on both, which nothing
guarantees on other CPUs or numpy versions.
"""

from __future__ import annotations

import numpy as np
import pytest
import reference_tasks as ref

from chpo_core.tasks import HybridVectorEnv, make_task

FLOAT_TOL = 1e-12  # two implementations with CPU-dispatched kernels: see the docstring

POINT_CASES = [
    ("moving", {"num_zones": 0}, ref.RefMoving),
    ("sliding", {"num_zones": 0}, ref.RefSliding),
    ("hardmove", {"num_zones": 0, "num_actuators": 4}, ref.RefHardMove),
    ("hardmove", {"num_zones": 0, "num_actuators": 10}, ref.RefHardMove),
    ("moving", {"num_zones": 4, "cost_mode": "entry"}, ref.RefMoving),
    ("moving", {}, ref.RefMoving),  # the task's defaults (12 zones, cost per step inside)
    ("moving", {"num_zones": 4, "cost_mode": "inside", "zone_layout": "blocking"}, ref.RefMoving),
    ("sliding", {"num_zones": 4, "cost_mode": "inside"}, ref.RefSliding),
    ("hardmove", {"num_zones": 4, "num_actuators": 6}, ref.RefHardMove),
    ("hardmove", {}, ref.RefHardMove),  # the task's defaults (12 zones, cost per step inside)
    ("hardmove", {"num_zones": 3, "cost_mode": "inside", "num_actuators": 8}, ref.RefHardMove),
]


@pytest.fixture(autouse=True)
def _multiply_squares(monkeypatch):
    # The core squares with ``a * a`` (bit-identical to Python's ``x * x``); Python's ``x ** 2``
    # differs from both by one ulp on ~0.09% of values (see the reference's module docstring).
    monkeypatch.setattr(ref, "SQUARE_MODE", "mul")


def _reference_from_core(ref_cls, task, state, i):
    """The reference env with the core ``task``'s zones and cost mode, in env ``i``'s state."""
    ref_kwargs = {"num_zones": task.num_zones, "cost_mode": task.cost_mode}
    if hasattr(task, "num_actuators"):
        ref_kwargs["num_actuators"] = task.num_actuators
    env = ref_cls(**ref_kwargs)
    zones = [tuple(c) if ok else None
             for c, ok in zip(state.zone_centres[i].tolist(), state.zone_valid[i], strict=True)]
    env.set_state(float(state.x[i]), float(state.y[i]), float(state.theta[i]),
                  float(state.target[i, 0]), float(state.target[i, 1]), zones,
                  v=float(state.v[i]), phi=float(state.phi[i]), step=int(state.step[i]))
    return env


def _actions(spec, rng, steps, n, bias_brake=False):
    k = rng.integers(0, spec.num_discrete, (steps, n))
    if bias_brake:  # more brakes and fewer accelerations: episodes that stop and succeed
        k = np.where(rng.random((steps, n)) < 0.3, 2, k)
    return k, rng.uniform(-1.2, 1.2, (steps, n, spec.num_params))


@pytest.mark.parametrize(("name", "kwargs", "ref_cls"), POINT_CASES,
                         ids=[f"{c[0]}-{i}" for i, c in enumerate(POINT_CASES)])
def test_point_tasks_match_reference_step_for_step(name, kwargs, ref_cls):
    task = make_task(name, **kwargs)
    n, steps = 40, 210
    env = HybridVectorEnv(task, num_envs=n, autoreset=False)
    env.reset(seed=100)
    refs = [_reference_from_core(ref_cls, task, env.state, i) for i in range(n)]
    for i in range(n):
        np.testing.assert_allclose(task.observe(env.state)[i], refs[i].obs(), rtol=0,
                                   atol=FLOAT_TOL)
    rng = np.random.default_rng(0)
    ks, ps = _actions(task.spec, rng, steps, n, bias_brake=name != "hardmove")
    alive = np.ones(n, dtype=bool)
    checked = ended = successes = costly = 0
    for t in range(steps):
        out = env.step(ks[t], ps[t])
        obs64 = task.observe(env.state)
        for i in np.flatnonzero(alive):
            r_obs, r_reward, r_cost, r_term, r_info = refs[i].step(int(ks[t, i]),
                                                                  ps[t, i].tolist())
            np.testing.assert_allclose(obs64[i], r_obs, rtol=0, atol=FLOAT_TOL)
            assert abs(out.reward[i] - r_reward) <= FLOAT_TOL
            assert out.cost[i, 0] == r_cost
            assert bool(out.terminated[i]) == r_term
            assert bool(out.info["success"][i]) == r_info["success"]
            assert bool(out.info["in_zone"][i]) == r_info["in_zone"]
            checked += 1
            costly += r_cost > 0
            if r_term:
                alive[i] = False
                ended += 1
                successes += r_info["success"]
        if not alive.any():
            break
    assert ended == n, "every episode ends within 201 steps"
    assert checked > n
    if kwargs.get("num_zones", 0) and name != "hardmove":
        assert costly > 0, "the comparison exercised the zone cost"


def test_reference_comparison_covers_successful_episodes():
    """A scripted controller's successful episodes agree too (random actions rarely succeed)."""
    from chpo_core.planners.point_controllers import scripted_policy

    for name, ref_cls in (("moving", ref.RefMoving), ("sliding", ref.RefSliding),
                          ("hardmove", ref.RefHardMove)):
        task = make_task(name, num_zones=4)
        policy = scripted_policy(task, avoid_zones=False)
        env = HybridVectorEnv(task, num_envs=20, autoreset=False)
        obs, _ = env.reset(seed=3)
        refs = [_reference_from_core(ref_cls, task, env.state, i) for i in range(20)]
        alive = np.ones(20, dtype=bool)
        successes = 0
        while alive.any():
            k, p = policy(obs, env, np.arange(20))
            out = env.step(k, p)
            for i in np.flatnonzero(alive):
                r_obs, r_reward, r_cost, r_term, r_info = refs[i].step(int(k[i]), p[i].tolist())
                assert abs(out.reward[i] - r_reward) <= FLOAT_TOL
                assert out.cost[i, 0] == r_cost and bool(out.terminated[i]) == r_term
                assert bool(out.info["success"][i]) == r_info["success"]
                if r_term:
                    alive[i] = False
                    successes += r_info["success"]
            obs = out.obs
        assert successes == 20
