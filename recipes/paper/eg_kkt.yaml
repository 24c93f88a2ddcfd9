# EG + KKT: EG fine-tuned with the KKT loss through the target's DMPC QP.
__base__: train_base.yaml
trainer:
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      dirpath: ${cwd}/runs/checkpoints/paper/eg_kkt
      filename: best
      monitor: val/loss
      mode: min
      save_last: true
      enable_version_counter: false  # a rerun replaces best.ckpt; nothing reads a stale one
  - class_path: swarmcast.train.replay.ReplayPreviousPredictions
    init_args:
      start_epoch: 0
  max_epochs: 5
data:
  kkt: true
  batch_size: 256
  max_samples: 20000
model:
  predictor:
    class_path: EvolveGCN
    init_args:
      hidden: 128
  kkt_alpha: 1.0
  kkt_beta: 0.1  # chosen on validation (small): beta 1 degraded accuracy, 0.1 improved it (issue 3 note)
  init_from: ${cwd}/runs/checkpoints/paper/eg/best.ckpt
