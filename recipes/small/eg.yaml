# EG: EvolveGCN-O on the dynamic communication graph (the paper's predictor).
__base__: train_base.yaml
trainer:
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      dirpath: runs/checkpoints/small/eg
      filename: best
      monitor: val/loss
      mode: min
      save_last: true
model:
  predictor:
    class_path: EvolveGCN
    init_args:
      hidden: 128
