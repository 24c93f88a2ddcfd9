# EvolveGCN (the paper's "EG" row) on the tiny dataset: CI-sized, one short epoch.
__base__: ../base/train.yaml
trainer:
  max_epochs: 1
  limit_train_batches: 4
  limit_val_batches: 2
  limit_test_batches: 2
model:
  predictor:
    class_path: EvolveGCN
    init_args: {hidden: 32}
data:
  dataset: datasets/tiny
  batch_size: 32
  max_samples: 2000
  successful_only: false
