# Shared training defaults for every predictor recipe (docs/predictors.md §0, §2.6): Adam 1e-4,
# hidden 128, the KKT weights (each predictor brings its own loss terms and their default weights;
# override them with model.loss_weights: {name: weight}). A recipe names this file as `__base__` and overrides it.
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 20
  log_every_n_steps: 10
  enable_checkpointing: true
model:
  lr: 1.0e-4
  kkt_alpha: 1.0
  kkt_beta: 0.0
  kkt_backend: condensed
data:
  batch_size: 256
  val_fraction: 0.2
  successful_only: true
  seed: 0
