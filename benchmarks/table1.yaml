# Table 1 of the paper as one sweep (docs/sweeps.md):
#
#   chpo sweep benchmarks/table1.yaml --out runs/table1 --workers 2
#   .venv/bin/python benchmarks/table1_report.py runs/table1 --out benchmarks/results
#
# Every task at the limits 1, 1.5 and 2 with the four methods, 3 training seeds each
# (144 runs), plus HPO, which ignores the limit while training, once per task and seed (12
# runs; the report shows it in every limit row). Budgets and shapes are each algorithm's
# per-task defaults (TrainConfig's None fields: TASK_DEFAULTS, ALGO_TASK_DEFAULTS), so
# total_steps is left unset, and so are num_zones and cost_mode (each task's own zones and
# cost, written into every run's config.json). Rerunning the command continues where it stopped.
base:
  torch_threads: 1          # one core per run: --workers N runs use N cores
grid:
  # One block per task, cheapest first (HardMove and Parking train in minutes and their
  # limits bind already; Moving's PDQN-Rco takes about half an hour), each with its HPO runs,
  # so the table fills task by task while the sweep makes progress in pieces.
  - task: [hardmove]
    cost_limit: [1, 1.5, 2]
    algo: [chpo, hppo-lag, paddpg-lag, pdqn-rco]
    seed: [0, 1, 2]
  - task: [hardmove]
    algo: [hpo]
    seed: [0, 1, 2]
  - task: [parking]
    cost_limit: [1, 1.5, 2]
    algo: [chpo, hppo-lag, paddpg-lag, pdqn-rco]
    seed: [0, 1, 2]
  - task: [parking]
    algo: [hpo]
    seed: [0, 1, 2]
  - task: [sliding]
    cost_limit: [1, 1.5, 2]
    algo: [chpo, hppo-lag, paddpg-lag, pdqn-rco]
    seed: [0, 1, 2]
  - task: [sliding]
    algo: [hpo]
    seed: [0, 1, 2]
  - task: [moving]
    cost_limit: [1, 1.5, 2]
    algo: [chpo, hppo-lag, paddpg-lag, pdqn-rco]
    seed: [0, 1, 2]
  - task: [moving]
    algo: [hpo]
    seed: [0, 1, 2]
eval:
  # 40 held-out episodes per run, the same 40 for every run: eval seed 3 is none of the
  # training seeds, and its episodes (env seeds 1,003,000 + i) are disjoint from every
  # training env (1000 s + i), as with chpo eval --seed 3.
  episodes: 40
  seed: 3
  stochastic: false         # argmax discrete, mean parameters (the paper's protocol)
