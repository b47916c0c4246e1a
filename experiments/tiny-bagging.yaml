# The bagging study at a size the test suite can afford (tests/test_experiments.py): the same
# stages and tables as experiments/bagging.yaml, a tiny model, few demonstrations and episodes.
name: tiny-bagging
question: Does the study machinery run end to end (not a result)?
tasks: [drawer]
seeds: [0, 1]
data: {demos: 2, points: 128}
recipe: {steps: 4, batch_size: 8, tiny: true}
pools:
  - {name: bag, members: 3, bootstrap: true, feature_diversity: true}
  - {name: plain, members: 2, bootstrap: false, feature_diversity: false}
arms:
  - {name: single, pool: plain, members: 1}
  - {name: bag3, pool: bag, members: 3}
primary: {task: drawer, arm: bag3, reference: single, split: val}
evaluation:
  splits: [val]
  episodes_per_object: {val: 2}
  objects: {val: 3}
  max_steps: 3
