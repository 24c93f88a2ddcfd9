# This 2-core machine: the small dataset, a few epochs on a subsample.
__base__: ../base/train.yaml
trainer:
  max_epochs: 3
  log_every_n_steps: 20
data:
  dataset: datasets/small
  batch_size: 256
  max_samples: 20000
