# Training the example rover (sim_nodes/examples/rover.py: obs 8, K 3, P 2, cost limit 5.0)
# through the nodes; the policy and the learner build their networks from its TaskSpec
# (task: from_spec) and take its cost limit (docs/robot_bridge.md, "Your own robot's shape"):
#   chpo-launch sim_nodes/examples/rover_train.yaml [-p learner.out_dir=runs/x] [--num-envs N]
# then evaluate with sim_nodes/examples/rover_eval.yaml. Give rollout_steps and total_steps
# to both the policy and the learner.
num_envs: 2
exit_on:
- learner
nodes:
- executable: chpo-learner
  params:
    out_dir: runs/ros_rover
    task: from_spec
    seed: 0
    rollout_steps: 120
    total_steps: 4800      # 20 epochs of 2 x 120 steps
    torch_threads: 1
- executable: chpo-recorder
  params:
    record_bag: false
- executable: chpo-policy
  params:
    mode: train
    task: from_spec
    seed: 0
    rollout_steps: 120
    total_steps: 4800
    torch_threads: 1
- name: rover
  cmd: [python, -m, sim_nodes.examples.rover]
  class: sim_nodes.examples.rover:RoverNode
  is_env: true             # one per env, with the start-up gates chpo-sim gets
  publishes: [task_spec, observation]
  subscribes: [action]
  offset_params: [seed]
  params:
    seed: 0                # env i gets seed + i
    mode: lockstep
    training_mode: true
