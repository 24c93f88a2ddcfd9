# This 2-core machine: the small dataset, a few epochs on a subsample. lr 1e-3 (not the paper's 1e-4):
# the CPU budget allows only a few hundred steps.
__base__: ../base/train.yaml
trainer:
  max_epochs: 3
  log_every_n_steps: 20
model:
  lr: 1.0e-3
data:
  dataset: ${cwd}/datasets/small
  batch_size: 256
  max_samples: 20000
