# Is the bootstrap's cost at 100 demonstrations what hides the ensemble's gain? (Each bagged member
# sees about 63% of the unique frames; the ensemble paper's members learnt from ~1.5M frames.) The
# bagging study's headline pair, one learner against five bagged members with feature diversity,
# trained on 400 demonstrations per task instead of 100, evaluated on the same 50 validation and
# 50 test cabinets and the same balanced episodes as results/bagging, so each row here stands
# beside its 100-demonstration row there. Both arms keep the recipe chosen at 100 demonstrations
# (the same effort for both: neither is searched again at 400). Three training seeds: an axis of
# the bagging study's, not its headline claim (that is results/bagging's, at five). Declared on
# 2026-12-25, before it ran.
#   bagbc study run experiments/bagging-data.yaml --plan --record results/bagging-data
#   bagbc study run experiments/bagging-data.yaml --record results/bagging-data
#   bagbc study report results/bagging-data --page docs/results/bagging-data.md
name: bagging-data
question: >-
  Trained on 400 demonstrations per task instead of 100, does a bagged ensemble with feature
  diversity succeed on cabinets it never saw more often than one learner?
tasks: [drawer, door]
seeds: [0, 1, 2]
data: {demos: 400, points: 512, per_group: 50, frame: centred}
recipe: {preset: cpu-small, steps: 2500, batch_size: 128, lr: 0.002}
pools:
  - {name: single, members: 1, bootstrap: false, feature_diversity: false}
  - {name: bagF, members: 5, bootstrap: true, feature_diversity: true}
arms:
  - {name: single, pool: single, members: 1}
  - {name: bagF5, pool: bagF, members: 5}
primary: {task: drawer, arm: bagF5, reference: single, split: test}
secondary:
  - {task: door, arm: bagF5, reference: single, split: test}
evaluation:
  num_envs: 2
  splits: [val, test]
  episodes_per_object: {val: 1, test: 2}
