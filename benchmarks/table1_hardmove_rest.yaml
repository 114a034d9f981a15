# The HardMove runs of benchmarks/table1.yaml that benchmarks/results/table1.json lacks
# (their run folders were lost with the machine), run at the same commit as its 33 rows.
base:
  torch_threads: 1
grid:
  - task: [hardmove]
    cost_limit: [2]
    algo: [pdqn-rco]
    seed: [0, 1, 2]
  - task: [hardmove]
    algo: [hpo]
    seed: [0, 1, 2]
eval:
  episodes: 40
  seed: 3
  stochastic: false
