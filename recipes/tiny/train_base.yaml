# CI-sized: a few batches of one epoch on the tiny dataset.
__base__: ../base/train.yaml
trainer:
  max_epochs: 1
  limit_train_batches: 4
  limit_val_batches: 2
  limit_test_batches: 2
  log_every_n_steps: 1
data:
  dataset: ${cwd}/datasets/tiny
  batch_size: 32
  max_samples: 2000
  successful_only: false
