"""compute_advantages and RolloutBuffer.finish against values computed by hand.

All hand calculations use gamma = 0.5 so every number is exact in binary floating point.
"""

from __future__ import annotations

import numpy as np
import pytest

from chpo_core.buffers import RolloutBuffer, compute_advantages

G = 0.5  # gamma of the hand-computed cases


def col(*values, dtype=float):
    """A (T, 1) column: one env."""
    return np.asarray(values, dtype=dtype)[:, None]


def no_end(t: int) -> np.ndarray:
    return np.zeros((t, 1), dtype=bool)


# ----------------------------------------------------------------- (a) lambda = 1, no episode end
# r = [1, 2, 3], V(s_0..2) = [0.5, 1.0, 1.5], V(s_3) = 2.0 (bootstrap), gamma = 0.5:
# A_2 = -1.5 + 3 + 0.5 * 2                               = 2.5
# A_1 = -1.0 + 2 + 0.5 * 3 + 0.25 * 2                    = 3.0
# A_0 = -0.5 + 1 + 0.5 * 2 + 0.25 * 3 + 0.125 * 2        = 2.5
# returns = A + V = [3.0, 4.0, 4.0]
CASE_A = {
    "rewards": col(1.0, 2.0, 3.0),
    "values": col(0.5, 1.0, 1.5),
    "next_values": col(1.0, 1.5, 2.0),
    "terminated": no_end(3),
    "episode_end": no_end(3),
}


def test_lambda_one_is_bootstrapped_t_step_return():
    adv, ret = compute_advantages(**CASE_A, gamma=G, lam=1.0)
    np.testing.assert_array_equal(adv, col(2.5, 3.0, 2.5))
    np.testing.assert_array_equal(ret, col(3.0, 4.0, 4.0))


def test_lambda_one_equals_paper_formula_on_random_data():
    # A_t = -V(s_t) + r_t + gamma r_{t+1} + ... + gamma^{T-1-t} r_{T-1} + gamma^{T-t} V(s_T)
    rng = np.random.default_rng(0)
    t_len, gamma = 12, 0.99
    r = rng.normal(size=(t_len, 1))
    v = rng.normal(size=(t_len + 1, 1))
    adv, _ = compute_advantages(r, v[:-1], v[1:], no_end(t_len), no_end(t_len), gamma, 1.0)
    for t in range(t_len):
        expected = -v[t, 0] + sum(gamma ** (j - t) * r[j, 0] for j in range(t, t_len))
        expected += gamma ** (t_len - t) * v[t_len, 0]
        assert adv[t, 0] == pytest.approx(expected, abs=1e-12)


# ----------------------------------------------------------------- (b) termination in the middle
# r = [1, 1, 1, 1], V = [1, 2, 3, 4], the episode terminates at t = 1, V(s_4) = 5.
# next_values[1] = 100 is garbage: a terminated step must not bootstrap.
# episode 1: A_1 = -2 + 1                 = -1
#            A_0 = -1 + 1 + 0.5 * 1       =  0.5   (no bootstrap, and nothing from t >= 2)
# episode 2: A_3 = -4 + 1 + 0.5 * 5                 = -0.5
#            A_2 = -3 + 1 + 0.5 * 1 + 0.25 * 5      = -0.25
CASE_B = {
    "rewards": col(1.0, 1.0, 1.0, 1.0),
    "values": col(1.0, 2.0, 3.0, 4.0),
    "next_values": col(2.0, 100.0, 4.0, 5.0),
    "terminated": col(False, True, False, False, dtype=bool),
    "episode_end": col(False, True, False, False, dtype=bool),
}
EXPECTED_B = col(0.5, -1.0, -0.25, -0.5)


def test_termination_cuts_and_does_not_bootstrap():
    adv, ret = compute_advantages(**CASE_B, gamma=G, lam=1.0)
    np.testing.assert_array_equal(adv, EXPECTED_B)
    np.testing.assert_array_equal(ret, EXPECTED_B + CASE_B["values"])
    # the value stored for the terminated step is irrelevant
    other = dict(CASE_B, next_values=col(2.0, -7.0, 4.0, 5.0))
    np.testing.assert_array_equal(compute_advantages(**other, gamma=G, lam=1.0)[0], EXPECTED_B)


# ----------------------------------------------------------------- (c) truncation in the middle
# As (b) but the episode is truncated at t = 1; the value of its final observation is 6.
# episode 1: A_1 = -2 + 1 + 0.5 * 6                 = 2.0   (bootstraps)
#            A_0 = -1 + 1 + 0.5 * 1 + 0.25 * 6      = 2.0   (still cut: nothing from t >= 2)
# episode 2 is unchanged: [-0.25, -0.5]
CASE_C = dict(CASE_B, next_values=col(2.0, 6.0, 4.0, 5.0),
              terminated=col(False, False, False, False, dtype=bool))
EXPECTED_C = col(2.0, 2.0, -0.25, -0.5)


def test_truncation_bootstraps_from_final_value_but_cuts_the_sum():
    adv, ret = compute_advantages(**CASE_C, gamma=G, lam=1.0)
    np.testing.assert_array_equal(adv, EXPECTED_C)
    np.testing.assert_array_equal(ret, EXPECTED_C + CASE_C["values"])
    # the cut: rewards after the truncation do not reach A_0, A_1
    later = dict(CASE_C, rewards=col(1.0, 1.0, 50.0, 50.0))
    adv_later, _ = compute_advantages(**later, gamma=G, lam=1.0)
    np.testing.assert_array_equal(adv_later[:2], EXPECTED_C[:2])


# ----------------------------------------------------------------- (d) lambda = 0: TD errors
# delta_t = r_t + gamma (1 - term_t) V(s_{t+1}) - V(s_t)
# case (a): [1 + 0.5*1.0 - 0.5, 2 + 0.5*1.5 - 1.0, 3 + 0.5*2.0 - 1.5] = [1.0, 1.75, 2.5]
# case (b): [1 + 0.5*2 - 1, 1 - 2, 1 + 0.5*4 - 3, 1 + 0.5*5 - 4]       = [1.0, -1.0, 0.0, -0.5]
# case (c): [1.0, 1 + 0.5*6 - 2, 0.0, -0.5]                             = [1.0, 2.0, 0.0, -0.5]
@pytest.mark.parametrize(("case", "expected"), [
    (CASE_A, col(1.0, 1.75, 2.5)),
    (CASE_B, col(1.0, -1.0, 0.0, -0.5)),
    (CASE_C, col(1.0, 2.0, 0.0, -0.5)),
])
def test_lambda_zero_gives_td_errors(case, expected):
    adv, ret = compute_advantages(**case, gamma=G, lam=0.0)
    np.testing.assert_array_equal(adv, expected)
    np.testing.assert_array_equal(ret, expected + case["values"])


# ----------------------------------------------------------------- (e) lambda = 0.95 vs reference
def reference_gae(r, v, v_next, term, end, gamma, lam):
    """Forward sums: A_t = sum_l (gamma lam)^l delta_{t+l}, up to and including the step that
    ends t's episode."""
    t_len, n = r.shape
    adv = np.zeros((t_len, n))
    for i in range(n):
        delta = [r[t, i] + gamma * (0.0 if term[t, i] else v_next[t, i]) - v[t, i]
                 for t in range(t_len)]
        for t in range(t_len):
            total, weight = 0.0, 1.0
            for u in range(t, t_len):
                total += weight * delta[u]
                if end[u, i]:
                    break
                weight *= gamma * lam
            adv[t, i] = total
    return adv


@pytest.mark.parametrize("lam", [0.95, 0.0, 1.0])
def test_gae_matches_reference_loop(lam):
    rng = np.random.default_rng(1)
    t_len, n = 20, 3
    r = rng.normal(size=(t_len, n))
    v = rng.normal(size=(t_len, n))
    v_next = rng.normal(size=(t_len, n))
    end = rng.random((t_len, n)) < 0.2
    term = end & (rng.random((t_len, n)) < 0.5)
    assert term.any() and (end & ~term).any()
    adv, ret = compute_advantages(r, v, v_next, term, end, 0.99, lam)
    np.testing.assert_allclose(adv, reference_gae(r, v, v_next, term, end, 0.99, lam),
                               rtol=0, atol=1e-12)
    # (f) returns = advantages + values
    np.testing.assert_array_equal(ret, adv + v)


def test_lambda_one_returns_are_discounted_returns_to_go():
    # (f) with lambda = 1 the returns are the bootstrapped discounted returns-to-go (Eqs. 6, 7)
    _, ret = compute_advantages(**CASE_B, gamma=G, lam=1.0)
    # episode 1: G_1 = 1, G_0 = 1 + 0.5 * 1 = 1.5; episode 2: G_3 = 1 + 0.5*5 = 3.5,
    # G_2 = 1 + 0.5 * 3.5 = 2.75
    np.testing.assert_array_equal(ret, col(1.5, 1.0, 2.75, 3.5))


# ----------------------------------------------------------------- (g) multi-env columns
def test_columns_are_independent_envs():
    no_end_case = {  # column 0: no episode end; T = 4 version of (a)
        "rewards": col(1.0, 2.0, 3.0, 0.0),
        "values": col(0.5, 1.0, 1.5, 2.0),
        "next_values": col(1.0, 1.5, 2.0, 4.0),
        "terminated": no_end(4),
        "episode_end": no_end(4),
    }
    cases = [no_end_case, CASE_B, CASE_C]
    stacked = {key: np.concatenate([c[key] for c in cases], axis=1) for key in CASE_B}
    adv, ret = compute_advantages(**stacked, gamma=G, lam=1.0)
    assert adv.shape == (4, 3) and ret.shape == (4, 3)
    # column 0 by hand: A_3 = -2 + 0 + 0.5*4 = 0; A_2 = -1.5 + 3 + 0.5*0 + 0.25*4 = 2.5;
    # A_1 = -1 + 2 + 0.5*3 + 0.25*0 + 0.125*4 = 3.0; A_0 = -0.5 + 1 + 1 + 0.75 + 0 + 0.25 = 2.5
    np.testing.assert_array_equal(adv[:, 0:1], col(2.5, 3.0, 2.5, 0.0))
    np.testing.assert_array_equal(adv[:, 1:2], EXPECTED_B)
    np.testing.assert_array_equal(adv[:, 2:3], EXPECTED_C)
    for i, case in enumerate(cases):
        single, _ = compute_advantages(**case, gamma=G, lam=0.95)
        multi, _ = compute_advantages(**stacked, gamma=G, lam=0.95)
        np.testing.assert_array_equal(multi[:, i:i + 1], single)


# ----------------------------------------------------------------- RolloutBuffer.finish
def test_buffer_finish_flattens_row_major_and_gives_costs_their_advantages():
    t_len, n, obs_dim, p_dim, m = 4, 3, 2, 2, 2
    buf = RolloutBuffer(t_len, n, obs_dim, p_dim, m)
    rng = np.random.default_rng(2)
    for t in range(t_len):
        for i in range(n):
            buf.obs[t, i] = [10 * t + i, -(10 * t + i)]
            buf.k[t, i] = 10 * t + i
            buf.p[t, i] = [t, i]
            buf.log_prob_discrete[t, i] = 10 * t + i + 0.25
            buf.log_prob_continuous[t, i] = -(10 * t + i)
    buf.rewards[:] = rng.normal(size=(t_len, n))
    buf.costs[:] = rng.random((t_len, n, m))
    buf.values_reward[:] = rng.normal(size=(t_len, n))
    buf.values_costs[:] = rng.normal(size=(t_len, n, m))
    buf.next_values_reward[:] = rng.normal(size=(t_len, n))
    buf.next_values_costs[:] = rng.normal(size=(t_len, n, m))
    buf.episode_end[1, 0] = buf.terminated[1, 0] = True
    buf.episode_end[2, 2] = True  # truncation
    batch = buf.finish(0.9, 0.8)
    b = t_len * n
    assert batch.obs.shape == (b, obs_dim) and batch.p.shape == (b, p_dim)
    assert batch.advantages_costs.shape == (b, m) and batch.returns_costs.shape == (b, m)
    assert batch.advantages_reward.shape == (b,) and batch.values_costs.shape == (b, m)
    for t in range(t_len):
        for i in range(n):
            row = t * n + i
            assert batch.k[row] == 10 * t + i
            np.testing.assert_array_equal(batch.obs[row], [10 * t + i, -(10 * t + i)])
            np.testing.assert_array_equal(batch.p[row], [t, i])
            assert batch.log_prob_discrete[row] == 10 * t + i + 0.25
            assert batch.log_prob_continuous[row] == -(10 * t + i)
            assert batch.values_reward[row] == buf.values_reward[t, i]
    adv_r, ret_r = compute_advantages(buf.rewards, buf.values_reward, buf.next_values_reward,
                                      buf.terminated, buf.episode_end, 0.9, 0.8)
    np.testing.assert_array_equal(batch.advantages_reward, adv_r.reshape(-1))
    np.testing.assert_array_equal(batch.returns_reward, ret_r.reshape(-1))
    for c in range(m):
        adv_c, ret_c = compute_advantages(buf.costs[..., c], buf.values_costs[..., c],
                                          buf.next_values_costs[..., c], buf.terminated,
                                          buf.episode_end, 0.9, 0.8)
        np.testing.assert_array_equal(batch.advantages_costs[:, c], adv_c.reshape(-1))
        np.testing.assert_array_equal(batch.returns_costs[:, c], ret_c.reshape(-1))
    # the two cost channels really are different (each got its own advantages)
    assert not np.allclose(batch.advantages_costs[:, 0], batch.advantages_costs[:, 1])


def test_buffer_cost_uses_same_estimator_as_reward():
    # a cost channel with the reward's data gets exactly the reward's advantages
    buf = RolloutBuffer(4, 1, 1, 1, 1)
    buf.rewards[:] = CASE_C["rewards"]
    buf.values_reward[:] = CASE_C["values"]
    buf.next_values_reward[:] = CASE_C["next_values"]
    buf.costs[..., 0] = CASE_C["rewards"]
    buf.values_costs[..., 0] = CASE_C["values"]
    buf.next_values_costs[..., 0] = CASE_C["next_values"]
    buf.terminated[:] = CASE_C["terminated"]
    buf.episode_end[:] = CASE_C["episode_end"]
    batch = buf.finish(G, 1.0)
    np.testing.assert_array_equal(batch.advantages_reward, EXPECTED_C[:, 0])
    np.testing.assert_array_equal(batch.advantages_costs[:, 0], EXPECTED_C[:, 0])
    np.testing.assert_array_equal(batch.returns_costs[:, 0], (EXPECTED_C + CASE_C["values"])[:, 0])
