# the ensemble paper Table 2: batch size x head dropout (single learners). Paper scale: preset robust,
# 150k steps; pass --steps for a smaller look. Give the dataset(s) with --data.
name: ensemble-table2
base:
  preset: robust
  members: 1
grid:
  batch_size: [128, 256, 512, 1024]
  model.head_dropout: [0.0, 0.15]
eval:
  episodes: 50
  seeds: [0, 1]
  split: all
