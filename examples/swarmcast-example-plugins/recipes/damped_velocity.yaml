# Fit DampedVelocity's time constant τ on a swarmcast dataset (any `swarmcast simulate` output; here
# the tiny preset: swarmcast simulate --config recipes/tiny/simulate.yaml in a swarmcast checkout).
#   swarmcast fit  --config recipes/damped_velocity.yaml
#   swarmcast test --config recipes/damped_velocity.yaml --ckpt_path runs/checkpoints/damped_velocity/last.ckpt
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 2
  limit_train_batches: 50
  limit_val_batches: 10
  log_every_n_steps: 10
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      dirpath: ${cwd}/runs/checkpoints/damped_velocity
      filename: best
      monitor: val/loss
      mode: min
      save_last: true
model:
  predictor:
    class_path: DampedVelocity   # the entry-point name, resolved through the plugin registry
    init_args:
      tau: 2.0
  lr: 1.0e-2                     # one scalar parameter: a large step is fine
data:
  dataset: ${cwd}/datasets/tiny
  batch_size: 64
  successful_only: false
