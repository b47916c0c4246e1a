# The cabinet study's own policies (results/cabinets: single learner and 3-member bagged ensemble,
# training seeds 0-2, 100 demonstrations, trained once), evaluated again with the design a paired
# comparison needs: every policy on the same balanced episodes of the 50 validation cabinets.
# It trains nothing. Arm bag1 is the ensemble's first member alone: a learner of the same
# recipe with bootstrap and feature diversity, so bag1 - single is what bootstrapping 100
# demonstrations costs one learner, and bag3 - bag1 what averaging three of them buys.
name: cabinets-paired
question: >-
  On 50 validation cabinets, all policies on the same balanced episodes, does the cabinet study's
  3-member bagged ensemble succeed more often than its single learner?
tasks: [drawer, door]
seeds: [0, 1, 2]
pools:
  - {name: single, members: 1, bootstrap: false, feature_diversity: false, trained: "results/cabinets/runs/{task}/single-s{seed}"}
  - {name: ensemble3, members: 3, bootstrap: true, feature_diversity: true, trained: "results/cabinets/runs/{task}/ensemble3-s{seed}"}
arms:
  - {name: single, pool: single, members: 1}
  - {name: bag1, pool: ensemble3, members: 1}
  - {name: bag3, pool: ensemble3, members: 3}
primary: {task: drawer, arm: bag3, reference: single, split: val}
evaluation:
  splits: [val]
  episodes_per_object: {val: 1}
