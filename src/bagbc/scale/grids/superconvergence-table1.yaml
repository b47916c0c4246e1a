# the super-convergence paper Table 1: Adam at a constant rate for 150k steps vs AdamW + OneCycle at 25k/50k/75k.
# (A grid of one axis whose values set several fields at once.)
name: superconvergence-table1
base:
  preset: onecycle
grid:
  schedule_steps:
    - {optimizer: adam, schedule: constant, lr: 0.0003, weight_decay: 0.000005, steps: 150000}
    - {optimizer: adamw, schedule: onecycle, steps: 25000}
    - {optimizer: adamw, schedule: onecycle, steps: 50000}
    - {optimizer: adamw, schedule: onecycle, steps: 75000}
eval:
  episodes: 10
  seeds: [0, 1, 2]
  split: all
