# PushCube (ManiSkill3's task, the demo's): the demo's two policies as a study. PushCube has no
# objects to hold out; what a learner never saw is the start state (cube and goal placed by the
# episode's seed), so the evaluation runs the same 100 start states, from seeds no demonstration
# used, for every arm and training seed, and the tables resample start states, then training
# seeds. The recipe is the demo's (150 motion-planned demonstrations converted to
# pd_ee_delta_pos, cpu-small, 2000 steps at batch 64), the same for every arm.
#   bagbc study run experiments/pushcube.yaml --plan
#   bagbc study run experiments/pushcube.yaml --record results/pushcube
#   bagbc study report results/pushcube --page docs/results/pushcube.md
# The student (bagbc distill of each seed's 5-member bagged pool into one learner, on the same
# demonstrations and their perturbed frames) asks whether the ensemble's gain survives at one
# learner's cost; its two endpoints were declared before any student trained. The deep ensemble
# (5 members from independent initialisations, each on all the data: no bootstrap, no F) asks
# whether the gain needs bagging at all; its endpoints too were declared before it trained. The
# DAgger student (4 rounds of 20 episodes from training start states, rolled out by the teacher,
# then by the student so far, every visited frame labelled by the teacher) asks whether the
# student's loss is its drift off the demonstrations' states; declared before it trained.
name: pushcube
question: >-
  On PushCube start states it never saw, does a bagged ensemble with feature diversity succeed
  more often than one learner trained on the same 150 demonstrations?
tasks: [PushCube-v1]
seeds: [0, 1, 2, 3, 4]
data: {demos: 150, control_mode: pd_ee_delta_pos, points: 512, per_group: 50, frame: world}
recipe: {preset: cpu-small, steps: 2000, batch_size: 64, lr: 0.002}
pools:
  - {name: single, members: 1, bootstrap: false, feature_diversity: false}
  - {name: bagF, members: 5, bootstrap: true, feature_diversity: true}
  - {name: student, members: 1, bootstrap: false, feature_diversity: false, distill_from: bagF}
  - {name: deep, members: 5, bootstrap: false, feature_diversity: false}
  - {name: student-dagger, members: 1, bootstrap: false, feature_diversity: false, distill_from: bagF,
     dagger_episodes: 20, dagger_rounds: 4}
arms:
  - {name: single, pool: single, members: 1}
  - {name: bagF1, pool: bagF, members: 1}
  - {name: bagF3, pool: bagF, members: 3}
  - {name: bagF5, pool: bagF, members: 5}
  - {name: student, pool: student, members: 1}
  - {name: deep5, pool: deep, members: 5}
  - {name: student-dagger, pool: student-dagger, members: 1}
primary: {task: PushCube-v1, arm: bagF5, reference: single, split: all}
secondary:
  - {task: PushCube-v1, arm: student, reference: single, split: all}
  - {task: PushCube-v1, arm: student, reference: bagF5, split: all}
  - {task: PushCube-v1, arm: deep5, reference: single, split: all}
  - {task: PushCube-v1, arm: bagF5, reference: deep5, split: all}
  - {task: PushCube-v1, arm: student-dagger, reference: student, split: all}
  - {task: PushCube-v1, arm: student-dagger, reference: bagF5, split: all}
evaluation:
  num_envs: 2
  splits: [all]
  episodes_per_object: {all: 100}
  max_steps: 100
