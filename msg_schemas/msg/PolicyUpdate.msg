# Announces new policy weights written by the learner. Published latched
# (TRANSIENT_LOCAL, RELIABLE, depth 1). The policy node verifies sha256 before loading the
# checkpoint (weights only, never pickled code) and swaps weights between steps.

# Stamp of publication.
std_msgs/Header header

# New policy version; actions produced with these weights carry it in policy_version.
uint32 version
# Absolute path of the checkpoint file (written atomically: temp file, fsync, rename).
string checkpoint_path
# Lower-case hex SHA-256 digest of the checkpoint file.
string sha256

# Learner epoch (update iteration) that produced the weights.
uint32 epoch
# Environment steps consumed by the learner so far.
uint64 global_step

# True if this epoch optimised the cost objective (safety), false for the reward objective.
bool cost_update
# Episodic cost estimate per cost signal at this epoch (length C, TaskSpec.cost_names order).
float64[] episodic_cost_estimate
# Lagrange multiplier per cost signal after the update (length C; empty if not used).
float64[] lagrange_multipliers
# Mean episodic reward of the episodes used in this epoch.
float64 episodic_reward
# Number of completed episodes used in this epoch.
uint32 num_episodes

# Transitions of the current policy version used for this update.
uint32 num_transitions_used
# Transitions from older policy versions received and discarded (not on-policy).
uint32 num_stale_transitions

# True: the same version and weights again, asking the policy for more transitions of it
# (the learner still lacks some: a recorder restarted live, a lost step). A policy already
# on this version answers another rollout's worth under it instead of holding its envs; a
# policy on an older version treats the message as an ordinary update.
bool top_up
