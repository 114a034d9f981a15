"""Contract tests run over every registered task (docs/tasks.md, "Common contract")."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import chpo_core  # noqa: F401  (registers the ids)
from chpo_core.gym_envs import GYM_IDS, SafetyGymnasiumAdapter
from chpo_core.tasks import TASK_NAMES, HybridVectorEnv, make_task
from chpo_core.tasks.base import validate_action

VARIANTS = [
    ("moving", {}),
    ("moving", {"num_zones": 0}),
    ("moving", {"zone_layout": "blocking", "cost_mode": "inside"}),
    ("sliding", {}),
    ("sliding", {"num_zones": 0}),
    ("hardmove", {"num_actuators": 4}),
    ("hardmove", {"num_actuators": 6}),
    ("hardmove", {"num_actuators": 8, "num_zones": 0}),
    ("hardmove", {"num_actuators": 10, "zone_layout": "blocking"}),
    ("parking", {}),
]
IDS = [f"{name}-{'-'.join(f'{k}={v}' for k, v in kw.items()) or 'default'}"
       for name, kw in VARIANTS]


def random_actions(spec, n: int, rng: np.random.Generator):
    # Some out-of-range parameters on purpose: they must be clipped, not rejected.
    return rng.integers(0, spec.num_discrete, n), rng.uniform(-1.3, 1.3, (n, spec.num_params))


def test_every_task_is_registered():
    assert set(TASK_NAMES) == set(GYM_IDS)
    for env_id in GYM_IDS.values():
        assert env_id in gym.registry


@pytest.mark.parametrize(("name", "kwargs"), VARIANTS, ids=IDS)
def test_spaces_and_dtypes(name, kwargs):
    env = gym.make(GYM_IDS[name], **kwargs)
    spec = env.unwrapped.task.spec
    assert isinstance(env.action_space, gym.spaces.Tuple)
    discrete, box = env.action_space.spaces
    assert isinstance(discrete, gym.spaces.Discrete) and discrete.n == spec.num_discrete
    assert box.shape == (spec.num_params,) and box.dtype == np.float32
    assert np.all(box.low == -1) and np.all(box.high == 1)
    assert env.observation_space.shape == (spec.obs_dim,)
    assert np.all(np.isfinite(env.observation_space.low))
    assert np.all(np.isfinite(env.observation_space.high))
    assert spec.param_mask.shape == (spec.num_discrete, spec.num_params)
    assert spec.param_mask.dtype == bool
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs in env.observation_space
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.dtype == np.float32
    assert isinstance(reward, float) and isinstance(terminated, bool)
    assert isinstance(info["cost"], float) and info["costs"].shape == (spec.num_costs,)


@pytest.mark.parametrize(("name", "kwargs"), VARIANTS, ids=IDS)
def test_check_env_passes_without_warnings(name, kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(GYM_IDS[name], render_mode="rgb_array", **kwargs)
        check_env(env.unwrapped)
        # Through the wrappers gymnasium.make adds (PassiveEnvChecker, OrderEnforcing) too.
        env.reset(seed=3)
        for _ in range(5):
            env.step(env.action_space.sample())


@pytest.mark.parametrize(("name", "kwargs"), VARIANTS, ids=IDS)
def test_rollout_stays_in_bounds_and_cost_nonnegative(name, kwargs):
    task = make_task(name, **kwargs)
    spec = task.spec
    env = HybridVectorEnv(task, num_envs=64)
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(1)
    low, high = spec.obs_low, spec.obs_high
    episodes = 0
    for _ in range(300):
        out = env.step(*random_actions(spec, 64, rng))
        for o in (out.obs, out.info["final_obs"]):
            assert o.dtype == np.float32 and np.all(np.isfinite(o))
            assert np.all(o >= low) and np.all(o <= high), "observation outside its space"
        assert out.cost.shape == (64, spec.num_costs) and np.all(out.cost >= 0)
        assert out.reward.shape == (64,) and np.all(np.isfinite(out.reward))
        assert not out.truncated.any()  # the tasks never truncate themselves
        episodes += int(out.terminated.sum())
    assert episodes > 0


@pytest.mark.parametrize(("name", "kwargs"), VARIANTS, ids=IDS)
def test_seeding_is_deterministic(name, kwargs):
    def run(seed):
        env = HybridVectorEnv(make_task(name, **kwargs), num_envs=8)
        rng = np.random.default_rng(123)
        trace = [env.reset(seed=seed)[0]]
        for _ in range(60):
            out = env.step(*random_actions(env.spec, 8, rng))
            trace += [out.obs, out.reward, out.cost, out.terminated]
        return trace

    a, b, c = run(7), run(7), run(8)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0])


@pytest.mark.parametrize(("name", "kwargs"), VARIANTS, ids=IDS)
def test_batch_equals_envs_stepped_one_by_one(name, kwargs):
    """Env i of a batch is bit-identical to a single env seeded with seed + i."""
    n, steps, seed = 6, 80, 11
    rng = np.random.default_rng(5)
    spec = make_task(name, **kwargs).spec
    actions = [random_actions(spec, n, rng) for _ in range(steps)]
    batch = HybridVectorEnv(make_task(name, **kwargs), num_envs=n)
    batch_trace = [batch.reset(seed=seed)[0]]
    for k, p in actions:
        out = batch.step(k, p)
        batch_trace.append((out.obs, out.reward, out.cost, out.terminated, out.info["final_obs"]))
    for i in range(n):
        single = gym.make(GYM_IDS[name], **kwargs).unwrapped
        single_vec = HybridVectorEnv(make_task(name, **kwargs), num_envs=1)
        obs, _ = single.reset(seed=seed + i)
        assert np.array_equal(obs, batch_trace[0][i])
        assert np.array_equal(single_vec.reset(seed=seed + i)[0][0], obs)
        episode_over = False
        for t, (k, p) in enumerate(actions):
            b_obs, b_rew, b_cost, b_term, b_final = batch_trace[t + 1]
            v = single_vec.step(k[i:i + 1], p[i:i + 1])
            assert np.array_equal(v.obs[0], b_obs[i]) and v.reward[0] == b_rew[i]
            assert np.array_equal(v.cost[0], b_cost[i]) and v.terminated[0] == b_term[i]
            if not episode_over:  # the Gymnasium env does not auto-reset
                obs, reward, terminated, _, info = single.step((k[i], p[i]))
                assert np.array_equal(obs, b_final[i]) and reward == b_rew[i]
                assert info["cost"] == b_cost[i].sum() and terminated == b_term[i]
                episode_over = terminated


def _trace(env: HybridVectorEnv, actions) -> list:
    out = [env.reset(seed=3)[0]]
    for k, p in actions:
        step = env.step(k, p)
        out += [step.obs, step.reward, step.cost, step.terminated, step.info["final_obs"],
                *env.state]
    return out


@pytest.mark.parametrize(("name", "kwargs"), VARIANTS, ids=IDS)
def test_reset_block_changes_no_result(name, kwargs):
    """Drawing several resets' uniforms per generator call gives every reset the same
    uniforms as drawing them one reset at a time (across block boundaries too)."""
    n, steps = 8, 500
    rng = np.random.default_rng(9)
    spec = make_task(name, **kwargs).spec
    actions = [random_actions(spec, n, rng) for _ in range(steps)]
    one_at_a_time = HybridVectorEnv(make_task(name, **kwargs), num_envs=n, reset_block=1)
    reference = _trace(one_at_a_time, actions)
    for block in (3, 16):
        env = HybridVectorEnv(make_task(name, **kwargs), num_envs=n, reset_block=block)
        trace = _trace(env, actions)
        assert all(np.array_equal(a, b) for a, b in zip(reference, trace, strict=True))
    # The test means something only if some env crossed a block boundary (its reset at
    # reset() and at least three more).
    resets_per_env = sum(step.astype(int) for step in reference[4::5 + len(env.state)])
    assert resets_per_env.max() >= 3


def test_reset_block_is_checked():
    with pytest.raises(ValueError, match="reset_block"):
        HybridVectorEnv(make_task("moving"), num_envs=2, reset_block=0)


def test_env_checkpoint_keeps_the_drawn_uniforms():
    """A checkpoint taken mid-block resumes bit-identically, and one written before reset
    blocks existed (generators at the next reset's draw, no saved uniforms) does too."""
    from chpo_core.checkpoint import env_state_dict, load_env_state

    task = make_task("hardmove", num_actuators=4)
    rng = np.random.default_rng(4)
    actions = [random_actions(task.spec, 5, rng) for _ in range(60)]
    for old_format in (False, True):
        env = HybridVectorEnv(task, num_envs=5, reset_block=1 if old_format else 16)
        env.reset(seed=1)
        for k, p in actions[:30]:
            obs = env.step(k, p).obs
        saved = env_state_dict(env, obs)
        if old_format:
            del saved["reset_uniforms"], saved["reset_cursor"]
        else:
            assert env.reset_cursor.min() > 0 and env.reset_cursor.max() < 16  # mid-block
        resumed = HybridVectorEnv(task, num_envs=5, reset_block=16)
        resumed.reset(seed=99)  # a different stream, overwritten by the load
        assert np.array_equal(load_env_state(resumed, saved), obs)
        for k, p in actions[30:]:
            a, b = env.step(k, p), resumed.step(k, p)
            assert np.array_equal(a.obs, b.obs) and np.array_equal(a.reward, b.reward)
            assert np.array_equal(a.cost, b.cost)
    wrong = HybridVectorEnv(task, num_envs=5, reset_block=4)
    wrong.reset(seed=0)
    with pytest.raises(ValueError, match="reset_uniforms"):
        load_env_state(wrong, env_state_dict(env, obs))


@pytest.mark.parametrize(("name", "kwargs"), VARIANTS, ids=IDS)
def test_autoreset_contract(name, kwargs):
    """SAME_STEP: the ending step's obs is the next episode's first; final_obs keeps the last."""
    task = make_task(name, **kwargs)
    env = HybridVectorEnv(task, num_envs=16)
    env.reset(seed=2)
    rng = np.random.default_rng(2)
    seen_end = False
    for _ in range(400):
        before_len = env._episode_length.copy()
        previous = env.state
        snapshot = [np.copy(f) for f in previous]
        k, p = random_actions(env.spec, 16, rng)
        # The task's step is pure: it leaves the state it is given intact (the runner then
        # owns the result and writes resets into it in place).
        task.step(previous, *validate_action(k, p, 16, env.spec.num_discrete,
                                             env.spec.num_params))
        assert all(np.array_equal(a, b) for a, b in zip(previous, snapshot, strict=True))
        out = env.step(k, p)
        done = out.info["done"]
        # The returned observation is the observation of the state the env now holds (a
        # reset must not be half-applied).
        assert np.array_equal(task.observe(env.state, np.float32), out.obs)
        assert np.array_equal(done, out.terminated | out.truncated)
        assert np.array_equal(out.obs[~done], out.info["final_obs"][~done])
        if done.any():
            seen_end = True
            assert np.array_equal(out.info["episode_length"][done], before_len[done] + 1)
            # The new episode's step counter is 0; the final observation shows the last step.
            assert np.all(env.state.step[done] == 0)
            col = -1 if name == "parking" else 9  # the step / max_step column
            assert np.all(out.info["final_obs"][done, col] > 0)
            assert np.all(out.obs[done, col] == 0)
            assert np.all(env._episode_length[done] == 0)
    assert seen_end
    # Gymnasium's vector API reports the same contract.
    venv = gym.make_vec(GYM_IDS[name], num_envs=4, **kwargs)
    assert type(venv).__name__.endswith("VectorEnv") and "Sync" not in type(venv).__name__
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    venv.reset(seed=0)
    for _ in range(300):
        obs, reward, terminated, truncated, info = venv.step(venv.action_space.sample())
        assert np.array_equal(info["_final_obs"], terminated | truncated)
        assert info["cost"].shape == (4,)


def test_truncation_request_is_reported_and_resets():
    env = HybridVectorEnv(make_task("moving"), num_envs=3)
    env.reset(seed=0)
    out = env.step(np.array([2, 2, 2]), np.zeros((3, 2)), truncate=np.array([False, True, False]))
    assert out.truncated.tolist() == [False, True, False]
    assert not out.terminated.any()
    assert env.state.step.tolist() == [1, 0, 1]


BAD_ACTIONS = [
    ("nan", lambda k, p: (k, np.where(np.arange(p.size).reshape(p.shape) == 1, np.nan, p)), "'p'"),
    ("inf", lambda k, p: (k, np.full_like(p, np.inf)), "'p'"),
    ("p wrong shape", lambda k, p: (k, p[:, :-1]), "'p'"),
    ("k wrong shape", lambda k, p: (k[:, None], p), "'k'"),
    ("k too big", lambda k, p: (k + 10_000, p), "'k'"),
    ("k negative", lambda k, p: (k - 10_000, p), "'k'"),
    ("k fractional", lambda k, p: (k + 0.5, p), "'k'"),
    ("k nan", lambda k, p: (np.full(k.shape, np.nan), p), "'k'"),
]


@pytest.mark.parametrize(("name", "kwargs"), [*VARIANTS[::3], VARIANTS[-1]],
                         ids=[*IDS[::3], IDS[-1]])
@pytest.mark.parametrize(("label", "corrupt", "field"), BAD_ACTIONS,
                         ids=[b[0] for b in BAD_ACTIONS])
def test_bad_actions_raise_value_error_naming_the_field(name, kwargs, label, corrupt, field):
    task = make_task(name, **kwargs)
    env = HybridVectorEnv(task, num_envs=4)
    env.reset(seed=0)
    state_before = env.state
    k, p = corrupt(np.zeros(4, dtype=np.int64), np.zeros((4, task.spec.num_params)))
    with pytest.raises(ValueError, match=field):
        env.step(k, p)
    assert env.state is state_before  # nothing was stepped
    single = gym.make(GYM_IDS[name], **kwargs)
    single.reset(seed=0)
    with pytest.raises(ValueError, match=field):
        single.step((k[0] if k.ndim == 1 else k[0:1], p[0]))


def test_error_message_names_env_and_value():
    env = HybridVectorEnv(make_task("moving"), num_envs=3)
    env.reset(seed=0)
    p = np.zeros((3, 2))
    p[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"p\[1\] = nan \(env 2\)"):
        env.step(np.zeros(3, dtype=int), p)
    with pytest.raises(ValueError, match=r"\[0, 3\), got 7 \(env 1\)"):
        env.step(np.array([0, 7, 0]), np.zeros((3, 2)))


def test_bad_task_kwargs_name_the_field():
    with pytest.raises(ValueError, match="num_actuators"):
        make_task("hardmove", num_actuators=5)
    with pytest.raises(ValueError, match="cost_mode"):
        make_task("moving", cost_mode="sometimes")
    with pytest.raises(ValueError, match="zone_layout"):
        make_task("sliding", zone_layout="random")
    with pytest.raises(ValueError, match="num_zones"):
        make_task("moving", num_zones=-1)
    with pytest.raises(ValueError, match="task"):
        make_task("flying")


def test_safety_gymnasium_adapter_returns_six_tuple():
    env = SafetyGymnasiumAdapter(gym.make("chpo/Moving-v0"))
    env.reset(seed=0)
    obs, reward, cost, terminated, truncated, info = env.step(env.action_space.sample())
    assert cost == info["cost"] and cost >= 0


def test_core_does_not_import_rclpy():
    """chpo_core imports and steps a task with rclpy made unimportable."""
    code = (
        "import sys; sys.modules['rclpy'] = None\n"
        "import numpy as np, chpo_core\n"
        "from chpo_core.tasks import HybridVectorEnv, make_task\n"
        "for name in chpo_core.TASK_NAMES:\n"
        "    env = HybridVectorEnv(make_task(name), 2); env.reset(seed=0)\n"
        "    env.step(np.zeros(2, dtype=int), np.zeros((2, env.spec.num_params)))\n"
        "import chpo_core.render, chpo_core.rollout, chpo_core.planners.point_controllers\n"
        "loaded = [m for m in sys.modules if sys.modules[m] is not None]\n"
        "assert not any(m == 'rclpy' or m.startswith('rclpy.') for m in loaded)\n"
        "print('ok')\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "ok"
