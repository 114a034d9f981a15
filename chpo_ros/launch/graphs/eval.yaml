# Evaluation through the nodes (see chpo_ros.launch.graph.evaluation_graph, which also takes the
# task and its arguments from the checkpoint's config):
#   chpo-launch chpo_ros/launch/graphs/eval.yaml -p policy.checkpoint=runs/ros_train/checkpoint.pt
# One sim runs max_episodes episodes (seed 1) answered deterministically by the checkpoint's
# policy, which logs every episode and, at the end, the mean return / cost / success rate.
# The sim's task parameters must match the checkpoint's network (the policy refuses otherwise).
num_envs: 1
exit_on: [sim]
nodes:
- executable: chpo-policy
  params:
    mode: eval
    checkpoint: runs/ros_train/checkpoint.pt
    deterministic: true
    seed: 1
- executable: chpo-sim
  params:
    task: moving
    task_kwargs: '{"num_zones": 4, "cost_mode": "entry", "zone_layout": "uniform"}'
    seed: 1
    max_episodes: 10
    exit_when_done: true
    mode: lockstep
