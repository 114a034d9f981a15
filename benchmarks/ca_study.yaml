# The C/A-ratio study (the paper's Figs. 7 and 8) as one sweep; docs/sweeps.md, "C/A ratios".
#
#   chpo sweep benchmarks/ca_study.yaml --out runs/ca_study --workers 2
#   .venv/bin/python benchmarks/table1_report.py runs/ca_study   # ca_study.png
#
# CHPO takes a reward update only while every cost estimate is <= limit + switch_margin, so
# a negative margin moves the switching threshold below the limit and raises the share of
# cost updates (the C/A ratio). At limit 1 the margins below put the threshold at 0.25,
# 0.5, 0.75 and 1 (on HardMove also 1.5, 2 and 3); the ratio each one realises depends on
# the task and is what the figure's x axis shows (the final switch/ca_ratio of
# progress.csv). If two margins realise about the same ratio on a task, add a margin
# between the neighbouring ones; if all of them realise about the same ratio, the task's
# cost estimate is above even the highest threshold most of the time, and margins above 0
# (thresholds above the limit) spread it. HardMove is such a task (its four margins realise
# 0.60-0.74; docs/sweeps.md, "C/A ratios"), hence its second block.
base:
  algo: chpo
  cost_limit: 1
grid:
  - task: [moving, sliding, hardmove, parking]
    switch_margin: [-0.75, -0.5, -0.25, 0]
    seed: [0, 1, 2]
  - task: [hardmove]
    switch_margin: [0.5, 1, 2]
    seed: [0, 1, 2]
eval:
  episodes: 40
  seed: 3
