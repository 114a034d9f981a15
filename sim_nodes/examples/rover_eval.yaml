# Evaluating a rover checkpoint (from sim_nodes/examples/rover_train.yaml) through the nodes:
#   chpo-launch sim_nodes/examples/rover_eval.yaml [-p policy.checkpoint=runs/x/checkpoint.pt]
# Each rover runs 10 episodes; the policy logs every episode and the means at the end. A
# robot of another shape is refused, naming each differing field with both values.
num_envs: 2
exit_on:
- rover
nodes:
- executable: chpo-policy
  params:
    mode: eval
    checkpoint: runs/ros_rover/checkpoint.pt
    seed: 1
- name: rover
  cmd: [python, -m, sim_nodes.examples.rover]
  class: sim_nodes.examples.rover:RoverNode
  is_env: true             # one per env, with the start-up gates chpo-sim gets
  publishes: [task_spec, observation]
  subscribes: [action]
  offset_params: [seed]
  params:
    seed: 100
    mode: lockstep
    max_episodes: 10
    exit_when_done: true
