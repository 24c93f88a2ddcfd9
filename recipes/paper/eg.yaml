# EG: EvolveGCN-O on the dynamic communication graph (the paper's predictor).
__base__: train_base.yaml
trainer:
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      dirpath: ${cwd}/runs/checkpoints/paper/eg
      filename: best
      monitor: val/loss
      mode: min
      save_last: true
      enable_version_counter: false  # a rerun replaces best.ckpt; nothing reads a stale one
  - class_path: swarmcast.train.replay.ReplayPreviousPredictions
    init_args:
      start_epoch: 1  # Epoch 0 trains on the true previous plan (+ noise), later epochs on EG's own
model:
  predictor:
    class_path: EvolveGCN
    init_args:
      hidden: 128
