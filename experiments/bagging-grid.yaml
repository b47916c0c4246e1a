# The ensemble paper's ablation axes at this machine's scale (its Tables 2 and 3): members M with
# and without feature diversity F, bagging against a deep ensemble (independent seeds, no
# bootstrap), batch size and head dropout. The paper measured these on training environments with
# 200 episodes; so does the train split here (40 cabinets x 5), beside 50 validation cabinets.
# Each arm's steps come from its own search on validation cabinets (the -long pools).
name: bagging-grid
question: >-
  Along the ensemble paper's own axes (members, feature diversity, bootstrap, batch, dropout), what
  does each ingredient change, on training and on validation cabinets?
tasks: [drawer, door]
seeds: [0, 1, 2]
data: {demos: 100, points: 512, per_group: 50, frame: centred}
recipe: {preset: cpu-small, steps: 2500, batch_size: 128, lr: 0.002}
pools:
  - {name: plain, members: 9, bootstrap: false, feature_diversity: false}
  - {name: bag, members: 5, bootstrap: true, feature_diversity: false}
  - {name: bagF, members: 9, bootstrap: true, feature_diversity: true}
  - {name: b512, members: 1, bootstrap: false, feature_diversity: false, batch_size: 512}
  - {name: b512-samples, members: 1, bootstrap: false, feature_diversity: false, batch_size: 512, steps: 625}
  - {name: dropout0, members: 1, bootstrap: false, feature_diversity: false, head_dropout: 0.0}
  - {name: dropout15, members: 1, bootstrap: false, feature_diversity: false, head_dropout: 0.15}
  - {name: plain-long, members: 1, bootstrap: false, feature_diversity: false, steps: 5000}
  - {name: bagF-long, members: 5, bootstrap: true, feature_diversity: true, steps: 5000}
arms:
  - {name: single, pool: plain, members: 1}
  - {name: deep3, pool: plain, members: 3}
  - {name: deep5, pool: plain, members: 5}
  - {name: deep9, pool: plain, members: 9}
  - {name: bag3, pool: bag, members: 3}
  - {name: bag5, pool: bag, members: 5}
  - {name: bagF3, pool: bagF, members: 3}
  - {name: bagF5, pool: bagF, members: 5}
  - {name: bagF9, pool: bagF, members: 9}
  - {name: batch512, pool: b512, members: 1}
  - {name: batch512-samples, pool: b512-samples, members: 1}
  - {name: dropout0, pool: dropout0, members: 1}
  - {name: dropout15, pool: dropout15, members: 1}
  - {name: single-long, pool: plain-long, members: 1}
  - {name: bagF5-long, pool: bagF-long, members: 5}
primary: {task: drawer, arm: bagF5, reference: single, split: val}
evaluation:
  num_envs: 2
  splits: [train, val]
  episodes_per_object: {train: 5, val: 2}
paper:
  - {arm: single, task: drawer, split: train, value: 0.615, source: "the ensemble paper, Table 3 (ManiSkill's PartNet-Mobility training cabinets, 200 episodes a cell; its M = 1 row is the robust learner, batch 1024 with head dropout)"}
  - {arm: bag3, task: drawer, split: train, value: 0.715, source: "the ensemble paper, Table 3 (ManiSkill's PartNet-Mobility training cabinets, 200 episodes a cell; its M = 1 row is the robust learner, batch 1024 with head dropout)"}
  - {arm: bagF3, task: drawer, split: train, value: 0.750, source: "the ensemble paper, Table 3 (ManiSkill's PartNet-Mobility training cabinets, 200 episodes a cell; its M = 1 row is the robust learner, batch 1024 with head dropout)"}
  - {arm: bag5, task: drawer, split: train, value: 0.785, source: "the ensemble paper, Table 3 (ManiSkill's PartNet-Mobility training cabinets, 200 episodes a cell; its M = 1 row is the robust learner, batch 1024 with head dropout)"}
  - {arm: bagF5, task: drawer, split: train, value: 0.805, source: "the ensemble paper, Table 3 (ManiSkill's PartNet-Mobility training cabinets, 200 episodes a cell; its M = 1 row is the robust learner, batch 1024 with head dropout)"}
  - {arm: single, task: door, split: train, value: 0.605, source: "the ensemble paper, Table 3 (ManiSkill's PartNet-Mobility training cabinets, 200 episodes a cell; its M = 1 row is the robust learner, batch 1024 with head dropout)"}
  - {arm: bag3, task: door, split: train, value: 0.685, source: "the ensemble paper, Table 3 (ManiSkill's PartNet-Mobility training cabinets, 200 episodes a cell; its M = 1 row is the robust learner, batch 1024 with head dropout)"}
  - {arm: bagF3, task: door, split: train, value: 0.715, source: "the ensemble paper, Table 3 (ManiSkill's PartNet-Mobility training cabinets, 200 episodes a cell; its M = 1 row is the robust learner, batch 1024 with head dropout)"}
  - {arm: bag5, task: door, split: train, value: 0.740, source: "the ensemble paper, Table 3 (ManiSkill's PartNet-Mobility training cabinets, 200 episodes a cell; its M = 1 row is the robust learner, batch 1024 with head dropout)"}
  - {arm: bagF5, task: door, split: train, value: 0.760, source: "the ensemble paper, Table 3 (ManiSkill's PartNet-Mobility training cabinets, 200 episodes a cell; its M = 1 row is the robust learner, batch 1024 with head dropout)"}
