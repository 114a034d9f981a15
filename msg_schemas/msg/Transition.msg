# One recorded environment step, joined by the recorder from an Observation (step k), the
# HybridAction answering it and the next Observation (step k + 1).
# Published RELIABLE with a deep history and written to an MCAP bag.

# Recorder sequence number, starting at 0 and incremented per transition; a gap means a
# transition was lost.
uint64 sequence
# Stamp when the transition was completed; frame_id names the env (e.g. "env_0").
std_msgs/Header header

# Episode of this step.
uint64 episode_id
# step_id of the observation the action answered.
uint32 step_id

# Observation the action answered (length obs_dim).
float32[] obs

# Discrete action index that was applied.
int32 discrete
# Continuous parameters that were applied (length num_params).
float32[] params
# Behaviour log-probability of the discrete part.
float64 log_prob_discrete
# Behaviour log-probability of the active continuous parameters given the discrete part.
float64 log_prob_continuous
# Policy version that produced the action (stale versions are not used on-policy).
uint32 policy_version
# Source of the applied action (HybridAction.SOURCE_* constants).
uint8 source

# Reward of the step.
float64 reward
# Costs of the step, ordered as TaskSpec.cost_names (length C).
float64[] costs

# Observation after the step (length obs_dim); for the bootstrap value when truncated.
float32[] next_obs

# True if the step ended the episode in a terminal state.
bool terminated
# True if the step ended the episode by a time limit or external stop.
bool truncated

# True if the task's goal was reached in this step.
bool success
# True if the task's safe fallback action was applied instead of a policy action.
bool fallback_applied
# True if the policy's action was invalid and rejected.
bool action_rejected
