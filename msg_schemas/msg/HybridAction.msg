# A hybrid (discrete + continuous) action answering one Observation.

# Action source: sampled from the policy.
uint8 SOURCE_POLICY = 0
# Action source: the task's safe fallback action.
uint8 SOURCE_FALLBACK = 1
# Action source: a human operator or external controller.
uint8 SOURCE_OPERATOR = 2

# Stamp when the action was computed; frame_id names the env (e.g. "env_0").
std_msgs/Header header

# Episode of the Observation this action answers.
uint64 episode_id
# step_id of the Observation this action answers.
uint32 step_id

# Discrete action index in [0, TaskSpec.num_discrete).
int32 discrete
# Continuous parameters (length TaskSpec.num_params); entries masked out by
# TaskSpec.param_mask for this discrete action are ignored.
float32[] params

# Behaviour log-probability of the discrete part, log pi(discrete | obs).
float64 log_prob_discrete
# Behaviour log-probability of the active continuous parameters given the discrete part,
# log pi(params | obs, discrete), summed over the unmasked parameters.
float64 log_prob_continuous

# Version of the policy weights that produced this action (PolicyUpdate.version).
uint32 policy_version
# One of the SOURCE_* constants.
uint8 source
