# The cabinet study's first training seed on drawers, run again by `bagbc study run`: the design of
# its first record (results/cabinets, written by the unseen-object study's script): the same 100
# demonstrations, recipe and training seed, and the same episodes (40 a split, episode seeds
# 1000000 on, each drawing its cabinet at random among the split's cabinets as then declared: all
# 40 training cabinets, the first 10 validation and the first 10 test ones), so that its success
# counts stand beside that record's (the "paper or record" column, per episode success rates).
# The record's own single learner runs the same episodes too (single-record), so that the page
# tells what the evaluation path gives from what the data's conversion changed (cameras unlit
# since 063afa5).
#   bagbc study run experiments/cabinets-rerun.yaml --record results/cabinets-rerun
#   bagbc study report results/cabinets-rerun --page docs/results/cabinets-rerun.md
name: cabinets-rerun
question: >-
  Does the study runner, on the first training seed of the cabinet study's drawers and the same
  episodes, give the success counts of that study's first record?
tasks: [drawer]
seeds: [0]
data: {demos: 100, points: 512, per_group: 50, frame: centred}
recipe: {preset: cpu-small, steps: 2500, batch_size: 128, lr: 0.002}
pools:
  - {name: single, members: 1, bootstrap: false, feature_diversity: false}
  - {name: ensemble3, members: 3, bootstrap: true, feature_diversity: true}
  # the first record's own weights (lit data, results/cabinets), evaluated by today's code on the
  # same episodes: what the evaluation path gives apart from the data's rendering
  - {name: single-record, members: 1, bootstrap: false, feature_diversity: false, trained: "results/cabinets/runs/{task}/single-s{seed}"}
arms:
  - {name: single, pool: single, members: 1}
  - {name: ensemble3, pool: ensemble3, members: 3}
  - {name: single-record, pool: single-record, members: 1}
primary: {task: drawer, arm: ensemble3, reference: single, split: test}
evaluation:
  num_envs: 1
  splits: [train, val, test]
  balanced: false
  objects: {val: 10, test: 10}
  episodes_per_object: {train: 1, val: 4, test: 4}
paper:
  - {arm: single, task: drawer, split: train, value: 0.650, source: &rec "results/cabinets, training seed 0 (26, 24 and 18 of 40 episodes for single; 25, 23 and 18 for ensemble3)"}
  - {arm: single, task: drawer, split: val, value: 0.600, source: *rec}
  - {arm: single, task: drawer, split: test, value: 0.450, source: *rec}
  - {arm: ensemble3, task: drawer, split: train, value: 0.625, source: *rec}
  - {arm: ensemble3, task: drawer, split: val, value: 0.575, source: *rec}
  - {arm: ensemble3, task: drawer, split: test, value: 0.450, source: *rec}
  - {arm: single-record, task: drawer, split: train, value: 0.650, source: *rec}
  - {arm: single-record, task: drawer, split: val, value: 0.600, source: *rec}
  - {arm: single-record, task: drawer, split: test, value: 0.450, source: *rec}
