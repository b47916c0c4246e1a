# The mobile robot's tasks, the challenge's other half of the score: pushing chairs and moving
# buckets, each alone and as one multi-task learner on both (the super-convergence paper's task
# one-hot). Points in the world frame, as the first mobile record (results/mobile) was made.
#   bagbc study run experiments/mobile.yaml --plan
#   bagbc study run experiments/mobile.yaml --record results/mobile-balanced
name: mobile
question: >-
  On chairs and buckets, does the 3-member bagged ensemble succeed more often than one learner,
  and does one learner of both tasks do as well as a learner of each?
tasks: [chair, bucket, chair+bucket]
seeds: [0, 1, 2]
data: {demos: 100, points: 512, per_group: 50, frame: world}
recipe: {preset: cpu-small, steps: 2500, batch_size: 128, lr: 0.002}
pools:
  - {name: single, members: 1, bootstrap: false, feature_diversity: false}
  - {name: ensemble3, members: 3, bootstrap: true, feature_diversity: true}
arms:
  - {name: single, pool: single, members: 1}
  - {name: ensemble3, pool: ensemble3, members: 3}
primary: {task: chair, arm: ensemble3, reference: single, split: test}
evaluation:
  num_envs: 2
  splits: [train, val, test]
  episodes_per_object: {train: 1, val: 1, test: 1}
