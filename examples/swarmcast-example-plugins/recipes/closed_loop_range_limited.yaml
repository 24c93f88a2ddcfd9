# Closed loop: every drone's DMPC fed by the trained DampedVelocity, messages over a 3 m radio
# (RangeLimited), on the test scenarios of datasets/tiny. Train first (recipes/damped_velocity.yaml):
#   swarmcast test --config recipes/closed_loop_range_limited.yaml
__task__: closed_loop
trainer:
  accelerator: cpu
  devices: 1
model:
  row: DampedVelocity (3 m radio)
  recipe: damped_velocity.yaml        # the predictor and its best.ckpt come from this recipe
  channels:
  - class_path: RangeLimited
    init_args:
      radius: 3.0
  output_dir: ${cwd}/runs/eval/damped_velocity_range_limited
data:
  dataset: ${cwd}/datasets/tiny
  split: test
  scenarios_per_batch: 1
