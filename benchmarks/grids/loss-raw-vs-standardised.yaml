# The papers' recipe issue, point 2: does bagbc's standardised loss help? ManiSkill-Learn's BC
# computes the MSE on raw actions; bagbc's non-paper presets on standardised ones. Measured on the
# demo task (make demo's dataset: PushCube-v1, 149 demonstrations, 512 points, pd_ee_delta_pos),
# make demo's learner (cpu-small, 2000 steps), two training seeds per loss, 50 episodes each on
# unseen seeds (1000000..1000049, 100-step limit). The state input stays standardised in both
# cells, so the loss is the one thing that changes.
#   bagbc sweep benchmarks/grids/loss-raw-vs-standardised.yaml --data demo-out/dataset --out loss-study
name: loss-raw-vs-standardised
base:
  preset: cpu-small
  steps: 2000
  members: 1
grid:
  loss: [raw, standardised]
  seed: [0, 1]
eval:
  episodes: 50
  seeds: [0]
  max_steps: 100
