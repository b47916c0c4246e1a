# the ensemble paper Table 3: ensemble members x feature diversity (robust learners, bootstrap).
name: ensemble-table3
base:
  preset: ensemble
  bootstrap: true
grid:
  members: [1, 3, 5, 10, 15, 20]
  feature_diversity: [false, true]
eval:
  episodes: 50
  seeds: [0, 1]
  split: all
