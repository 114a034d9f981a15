# Static description of one task (simulated or real) served by a sim node or robot bridge.
#
# Published latched (durability TRANSIENT_LOCAL, reliability RELIABLE, depth 1) on the
# env namespace's `task_spec` topic. The policy, recorder and learner check every array
# shape against this message and refuse to run on a mismatch.
# Notation: K = num_discrete, P = num_params, C = len(cost_names).

# Stamp of publication; frame_id unused.
std_msgs/Header header

# Interface revision of this message layout; bump when field meanings change.
uint32 INTERFACE_VERSION = 1
# Value of INTERFACE_VERSION the publisher was built with.
uint32 interface_version

# Registered task name (e.g. a chpo_core task id, or the Gymnasium id behind a bridge).
string task_name

# Length of Observation.obs.
uint32 obs_dim
# Number K of discrete actions; HybridAction.discrete is in [0, K).
uint32 num_discrete
# Number P of continuous parameters; HybridAction.params has length P.
uint32 num_params

# Row-major K*P mask: param_mask[k * P + j] is true iff parameter j is used by discrete
# action k. Unused parameters are ignored by the task and excluded from log-probabilities.
bool[] param_mask

# Lower bounds of the P continuous parameters (length P).
float32[] param_low
# Upper bounds of the P continuous parameters (length P).
float32[] param_high

# Optional lower bounds of the observation (length obs_dim, or empty if unbounded/unknown).
float32[] obs_low
# Optional upper bounds of the observation (length obs_dim, or empty if unbounded/unknown).
float32[] obs_high

# Names of the C cost signals, in the order used by Observation.costs and Transition.costs.
string[] cost_names
# Per-cost episodic limits d_i of the constrained problem (length C).
float64[] cost_limits

# Discrete part of the safe fallback action applied when no valid action arrives in time.
int32 fallback_discrete
# Continuous part of the safe fallback action (length P).
float32[] fallback_params

# Nominal duration of one environment step in seconds (1 / rate_hz in real-time mode).
float64 step_period
# Episode length after which the episode is truncated (0 = no time limit).
uint32 max_episode_steps
