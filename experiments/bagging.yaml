# Does bagging help on unseen objects? The headline comparison of the ensemble paper's method
# against one learner, designed to settle it: five training seeds, 50 validation and 50 test
# cabinets per task, every policy on the same balanced episodes, the primary endpoint declared
# here before the run. Every member of a pool trains with the same recipe (the cabinet study's,
# chosen on validation cabinets); an arm is its pool's first M members, so M = 1, 3 and 5 of the
# bagged pool cost one training.
#   bagbc study run experiments/bagging.yaml --plan      # what it costs on this machine
#   bagbc study run experiments/bagging.yaml             # studies/bagging/, resumable
#   bagbc study report results/bagging --page docs/results/bagging.md   # the record's page
name: bagging
question: >-
  On cabinets it never saw, does a bagged ensemble with feature diversity (the ensemble paper's
  method) succeed more often than one learner trained on the same 100 demonstrations?
tasks: [drawer, door]
seeds: [0, 1, 2, 3, 4]
data: {demos: 100, points: 512, per_group: 50, frame: centred}
recipe: {preset: cpu-small, steps: 2500, batch_size: 128, lr: 0.002}
# The primary endpoint is as first declared (2026-12-22, commit 2a8cf23); what came later:
amendments:
  - "2026-12-23 (commit b5b26d2), drawer seeds 0-2 recorded, seed 3 training, the door not begun: the -long pools, the selections single-tuned and bagF5-tuned (steps 2500 or 5000 per task, on validation cabinets of seeds 0-2) and the secondary endpoints on door bagF5 − single and on bagF5-tuned − single-tuned"
  - "2026-12-23 (commit acbf557): the single-dropout arm (the warning's baseline, validation only)"
  - "2026-12-24 (commit fef7d63): the deep pool, its arm deep5 and the secondary endpoint deep5 − single on drawer test, before the deep pool trained"
pools:
  - {name: single, members: 1, bootstrap: false, feature_diversity: false}
  - {name: bagF, members: 5, bootstrap: true, feature_diversity: true}
  - {name: single-long, members: 1, bootstrap: false, feature_diversity: false, steps: 5000}
  - {name: bagF-long, members: 5, bootstrap: true, feature_diversity: true, steps: 5000}
  - {name: deep, members: 5, bootstrap: false, feature_diversity: false}
arms:
  - {name: single, pool: single, members: 1}
  - {name: bagF1, pool: bagF, members: 1}
  - {name: bagF3, pool: bagF, members: 3}
  - {name: bagF5, pool: bagF, members: 5}
  - {name: single-long, pool: single-long, members: 1}
  - {name: bagF5-long, pool: bagF-long, members: 5}
  # the length-free baseline of the disagreement warning: the single learner's own spread over 8
  # passes with dropout on (its actions, and so its outcomes, are the single arm's)
  - {name: single-dropout, pool: single, members: 1, dropout_samples: 8, splits: [val]}
  # a deep ensemble: five independent members on all the frames (no bootstrap, no F), to tell the
  # bootstrap's cost at 100 demonstrations from the averaging's gain
  - {name: deep5, pool: deep, members: 5}
# The same tuning effort for both: per task, steps 2500 or 5000 chosen on the validation cabinets
# (the recipe above was chosen for the single learner alone), on training seeds 0-2; only the
# winner trains for the other seeds and meets the test cabinets.
selections:
  - {name: single-tuned, candidates: [single, single-long], seeds: [0, 1, 2]}
  - {name: bagF5-tuned, candidates: [bagF5, bagF5-long], seeds: [0, 1, 2]}
primary: {task: drawer, arm: bagF5, reference: single, split: test}
secondary:
  - {task: door, arm: bagF5, reference: single, split: test}
  - {task: drawer, arm: bagF5-tuned, reference: single-tuned, split: test}
  - {task: door, arm: bagF5-tuned, reference: single-tuned, split: test}
  - {task: drawer, arm: deep5, reference: single, split: test}
evaluation:
  num_envs: 2
  splits: [val, test]
  episodes_per_object: {val: 1, test: 2}
