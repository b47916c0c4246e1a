# The chairs' recipe, chosen on validation chairs before any study of them meets its test chairs
# (the chairs-and-buckets issue, item 3): the camera rig all around the robot, and how long the
# carry must train (the privileged-state learner needed 10000 steps to push chairs; the point-cloud
# learner at 2500 pushes 0.07 of training chairs). One learner per seed; test chairs take no part.
#   bagbc study run experiments/chair-recipe.yaml --plan
#   bagbc study run experiments/chair-recipe.yaml --record results/chair-recipe
#   bagbc study report results/chair-recipe --page docs/results/chair-recipe.md
name: chair-recipe
question: >-
  Does one point-cloud learner on the panoramic rig push more validation chairs after 10000 steps
  than after 2500?
tasks: [chair]
seeds: [0, 1, 2]
data: {demos: 100, points: 512, per_group: 50, frame: world, rig: panoramic}
recipe: {preset: cpu-small, steps: 2500, batch_size: 128, lr: 0.002}
pools:
  - {name: single, members: 1, bootstrap: false, feature_diversity: false}
  - {name: single-long, members: 1, bootstrap: false, feature_diversity: false, steps: 10000}
arms:
  - {name: single, pool: single, members: 1}
  - {name: single-long, pool: single-long, members: 1}
primary: {task: chair, arm: single-long, reference: single, split: val}
evaluation:
  num_envs: 2
  splits: [train, val]
  episodes_per_object: {train: 1, val: 1}
