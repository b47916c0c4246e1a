# the ensemble paper Table 3: its 8 rows (robust learners: batch 1024, head dropout 0.15).
# Row 1 is a single learner on the full data, without bootstrap or feature diversity (Table 2's
# row 8); then M = 3 and 5 without and with feature diversity, and M = 10, 15, 20 with it, every
# ensemble on bootstrap resamples. Paper scale: 150k steps; pass --steps for a smaller look.
#
# Evaluation: the paper's count, 200 episodes per cell on the training environments (§3.3).
# Cost on this project's 2-core CPU, from the README's measured ~58 evaluation env steps/s (a
# 20-member policy runs at ~0.8 of that): up to 200 x 400 steps / 58 = ~23 min per cell on a cabinet
# task, ~3.5 h for the 8 cells, before training (20 members x 150k steps is GPU work).
name: ensemble-table3
base:
  preset: ensemble
cells:
  - {label: M1, members: 1, bootstrap: false, feature_diversity: false}
  - {label: M3, members: 3, bootstrap: true, feature_diversity: false}
  - {label: M3-F, members: 3, bootstrap: true, feature_diversity: true}
  - {label: M5, members: 5, bootstrap: true, feature_diversity: false}
  - {label: M5-F, members: 5, bootstrap: true, feature_diversity: true}
  - {label: M10-F, members: 10, bootstrap: true, feature_diversity: true}
  - {label: M15-F, members: 15, bootstrap: true, feature_diversity: true}
  - {label: M20-F, members: 20, bootstrap: true, feature_diversity: true}
eval:
  episodes: 200
  seeds: [0]
  split: train
