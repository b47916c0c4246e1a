# the super-convergence paper Table 1: Adam at a constant rate for 150k steps vs AdamW + OneCycle
# at 25k/50k/75k (the baseline model, all the data). The paper names neither OneCycle's max_lr nor
# AdamW's weight decay: the onecycle preset's 1e-3 and 1e-2 are bagbc's choices.
#
# Evaluation: the paper's count, 10 trials per environment (Table 1): 10 episodes per training
# object of the task (40 procedural training cabinets: 400 episodes). The paper's validation row
# is `bagbc eval CELL --split test --episodes 100` (10 unseen cabinets x 10). Cost on this
# project's 2-core CPU, from the README's measured ~58 evaluation env steps/s: up to 400 x 400 steps
# / 58 = ~46 min per cell, ~3 h for the 4 cells, before training.
name: superconvergence-table1
base:
  preset: onecycle
cells:
  - {label: adam-150k, optimizer: adam, schedule: constant, lr: 0.0003, weight_decay: 0.000005, steps: 150000}
  - {label: onecycle-25k, optimizer: adamw, schedule: onecycle, steps: 25000}
  - {label: onecycle-50k, optimizer: adamw, schedule: onecycle, steps: 50000}
  - {label: onecycle-75k, optimizer: adamw, schedule: onecycle, steps: 75000}
eval:
  episodes_per_object: 10
  seeds: [0]
  split: train
