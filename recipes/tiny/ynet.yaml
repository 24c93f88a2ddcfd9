# Y-Net extended to 3-D (docs/predictors.md §2.2): voxel U-Net with goal and waypoint-conditioned trajectory
# decoders, trained on heatmap BCE only (YNet3D weighs its l2 term 0, as the reference). CI-sized grid and channels.
__base__: train_base.yaml
trainer:
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      dirpath: ${cwd}/runs/checkpoints/tiny/ynet
      filename: best
      monitor: val/ade  # the BCE is no position error
      mode: min
      save_last: true
      enable_version_counter: false  # a rerun replaces best.ckpt; nothing reads a stale one
model:
  predictor:
    class_path: YNet3D
    init_args:
      grid: [4, 8, 8]
      voxel: 1.6
      box_offset: [1.2, 0.0, 0.0]
      encoder_channels: [8, 16]
      decoder_channels: [16, 8]
      loss_scale: 1000.0
