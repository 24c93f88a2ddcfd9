# Constant velocity: the floor every learned row must beat (no training: run `swarmcast test`).
__base__: train_base.yaml
trainer:
  max_epochs: 0
model:
  predictor:
    class_path: ConstantVelocity
