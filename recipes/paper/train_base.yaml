# The paper's schedule on the 450k-sample dataset (GPU).
__base__: ../base/train.yaml
trainer:
  max_epochs: 50
  accelerator: auto
data:
  dataset: ${cwd}/datasets/paper
  batch_size: 512
  num_workers: 4
