# Lockstep CHPO training through the nodes (= chpo_ros.launch.graph.training_graph's):
#   chpo-launch chpo_ros/launch/graphs/train.yaml [--num-envs N] [-p learner.out_dir=runs/x] [--processes]
# 4 sims (/env_0 .. /env_3) -> policy -> recorder -> learner; stops when the learner is done
# (total_steps / (num_envs * rollout_steps) epochs). Seeds as headless `chpo train --seed 0`:
# sim env i gets seed + i (so 1000 s + i for seed s), the policy and the learner get s. To
# change the seed to s, set sim.seed=1000*s, policy.seed=s and learner.seed=s together; any
# other TrainConfig field must be given to both the policy and the learner.
# All nodes in one process with the numpy actor (composed: true, rollout_actor: numpy): the
# configuration that meets the lockstep goals (docs/ros_performance.md); --processes runs
# one process per node (a node can then be restarted alone).
num_envs: 4
exit_on:
- learner
composed: true
nodes:
- executable: chpo-learner
  params:
    out_dir: runs/ros_train
    task: moving
    num_zones: 4          # the 4-zone, entry-cost Moving the sims serve (task_kwargs below)
    cost_mode: entry
    seed: 0
    rollout_steps: 200
    total_steps: 40000
    torch_threads: 1
    rollout_actor: numpy
- executable: chpo-recorder
  params:
    record_bag: true   # to runs/bags/transitions_<date>_<time>_<pid>
- executable: chpo-policy
  params:
    mode: train
    task: moving
    num_zones: 4
    cost_mode: entry
    seed: 0
    rollout_steps: 200
    total_steps: 40000
    torch_threads: 1
    rollout_actor: numpy
- executable: chpo-sim
  params:
    task: moving
    task_kwargs: '{"num_zones": 4, "cost_mode": "entry", "zone_layout": "uniform"}'
    seed: 0
    mode: lockstep
    training_mode: true
