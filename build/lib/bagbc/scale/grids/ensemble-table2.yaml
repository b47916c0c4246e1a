# the ensemble paper Table 2: its 8 rows, batch size 128/256/512/1024 x head dropout off/on
# (single learners, no bootstrap, all the data). Paper scale: preset robust, 150k steps; pass
# --steps for a smaller look. Give the dataset(s) with --data.
#
# Evaluation: the paper's count, 200 episodes per cell on the training environments (§3.3).
# Cost on this project's 2-core CPU, from the README's measured ~58 evaluation env steps/s (small
# policy, one env; the baseline-size policy is slower): up to 200 x 400 steps / 58 = ~23 min per
# cell on a cabinet task (episodes end at success), ~3 h for the 8 cells, before training.
name: ensemble-table2
base:
  preset: robust
  members: 1
  bootstrap: false
grid:
  batch_size: [128, 256, 512, 1024]
  model.head_dropout: [0.0, 0.15]
eval:
  episodes: 200
  seeds: [0]
  split: train
