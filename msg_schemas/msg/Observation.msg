# One observation of one environment, published by the sim node (the time authority).
#
# Lockstep contract: the sim publishes step_id = k, the policy answers a HybridAction
# with the same (episode_id, step_id); the sim steps once and publishes step_id = k + 1
# carrying the reward, costs and end flags of that step. step_id = 0 is the first
# observation after a reset (reward 0, costs 0, all flags false).

# Stamp when the observation was taken; frame_id names the env (e.g. "env_0").
std_msgs/Header header

# Episode counter of this env, incremented at every reset.
uint64 episode_id
# Step index within the episode; pairs actions with observations (never timestamps).
uint32 step_id

# Observation vector (length TaskSpec.obs_dim).
float32[] obs

# Reward of the step that led to this observation (0 for step_id = 0).
float64 reward
# Costs of the step that led to this observation, ordered as TaskSpec.cost_names (length C).
float64[] costs

# True if the episode ended in a terminal state (no bootstrapping from obs).
bool terminated
# True if the episode was cut by a time limit or external stop (bootstrap from obs).
bool truncated

# True if the task's goal was reached in the step that led to this observation.
bool success
# True if that step used the task's safe fallback action (late or missing action).
bool fallback_applied
# True if the received action was invalid (bad ids, shape or out of range) and rejected.
bool action_rejected
