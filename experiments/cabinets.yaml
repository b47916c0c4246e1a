# The cabinet study: one learner against the 3-member bagged ensemble with feature diversity (the
# ensemble paper's method at M = 3) on drawers and doors, on training, validation and unseen test
# cabinets, with the paired, balanced design: every policy on the same episodes, each cabinet of a
# split equally often. The recipe is the one chosen on validation cabinets (docs/results/cabinets-paired.md
# names the search); test cabinets only enter this final table. Its first record
# (results/cabinets) predates this design: its episodes drew their cabinets at random.
#   bagbc study run experiments/cabinets.yaml --plan
#   bagbc study run experiments/cabinets.yaml --record results/cabinets-balanced
name: cabinets
question: >-
  On drawers and doors, does the 3-member bagged ensemble succeed more often than one learner, on
  the cabinets it was trained on and on cabinets it never saw?
tasks: [drawer, door]
seeds: [0, 1, 2]
data: {demos: 100, points: 512, per_group: 50, frame: centred}
recipe: {preset: cpu-small, steps: 2500, batch_size: 128, lr: 0.002}
pools:
  - {name: single, members: 1, bootstrap: false, feature_diversity: false}
  - {name: ensemble3, members: 3, bootstrap: true, feature_diversity: true}
arms:
  - {name: single, pool: single, members: 1}
  - {name: ensemble3, pool: ensemble3, members: 3}
primary: {task: drawer, arm: ensemble3, reference: single, split: test}
evaluation:
  num_envs: 2
  splits: [train, val, test]
  episodes_per_object: {train: 1, val: 1, test: 1}
