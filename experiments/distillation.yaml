# Distillation: one student learns the 5-member bagged ensemble's mean action (bagbc distill: the
# teacher labels the demonstrations' frames and their perturbed copies), so that it acts at one
# learner's cost. Is it as good as its teacher, and better than a learner of the expert's data
# alone? Every arm on the same balanced episodes of validation and test cabinets. The single and
# bagF pools are the bagging study's runs (same data, recipe and seeds), so only the students
# train and are evaluated here (the single and bagF5 arms' evaluations are the bagging study's,
# evaluation.reuse): run experiments/bagging.yaml first.
#   bagbc study run experiments/distillation.yaml --plan
name: distillation
question: >-
  On cabinets it never saw, does one student distilled from the bagged ensemble succeed as often as
  its teacher, and more often than one learner trained on the demonstrations alone?
tasks: [drawer, door]
seeds: [0, 1, 2, 3, 4]
data: {demos: 100, points: 512, per_group: 50, frame: centred}
recipe: {preset: cpu-small, steps: 2500, batch_size: 128, lr: 0.002}
pools:
  - {name: single, members: 1, bootstrap: false, feature_diversity: false, trained: "studies/bagging/runs/{task}/single-s{seed}"}
  - {name: bagF, members: 5, bootstrap: true, feature_diversity: true, trained: "studies/bagging/runs/{task}/bagF-s{seed}"}
  - {name: student, members: 1, bootstrap: false, feature_diversity: false, distill_from: bagF}
arms:
  - {name: single, pool: single, members: 1}
  - {name: bagF5, pool: bagF, members: 5}
  - {name: student, pool: student, members: 1}
primary: {task: drawer, arm: student, reference: single, split: test}
evaluation:
  num_envs: 2
  splits: [val, test]
  episodes_per_object: {val: 1, test: 2}
  reuse: [studies/bagging]
