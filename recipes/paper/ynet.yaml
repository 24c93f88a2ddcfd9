# Y-Net extended to 3-D (docs/predictors.md §2.2): the spec's full model (16×32×32 voxels, encoder
# [16,32,32,64], decoders [64,32,32,16], 3,285,802 parameters), heatmap BCE × 1000 only (l2 weighted 0 by YNet3D,
# as the reference), Adam lr 1e-4 (base), on the GPU schedule of train_base.yaml.
# Deviation from §2.2, argued from the data: the box is shifted 1.2 m along +x and uses 0.3 m voxels
# (x ∈ [-3.6, 6.0], y ∈ [-4.8, 4.8], z ∈ [-2.4, 2.4] m around p̂_j(k)) instead of a centred ±3.2 m box
# of 0.2 m voxels: the simulated plans reach ≈5.3 m ahead and ≈3 m behind in 16 steps (the spec
# assumed 0.5 m/s), and the centred box would clamp 20% of the future points (ADE floor 0.20 m,
# 0.84 m at step 16, measured on datasets/small); with this box no plan point is clamped.
# Cost: ≈0.4 s per training sample on 1 CPU thread — GPU only; training activations ≈34 MB per
# sample [measured on CPU], ≈17 GB at batch 512.
__base__: train_base.yaml
trainer:
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      dirpath: ${cwd}/runs/checkpoints/paper/ynet
      filename: best
      monitor: val/ade  # the BCE is no position error
      mode: min
      save_last: true
      enable_version_counter: false  # a rerun replaces best.ckpt; nothing reads a stale one
model:
  lr: 1.0e-4
  predictor:
    class_path: YNet3D
    init_args:
      grid: [16, 32, 32]
      voxel: 0.3
      box_offset: [1.2, 0.0, 0.0]
      encoder_channels: [16, 32, 32, 64]
      decoder_channels: [64, 32, 32, 16]
      loss_scale: 1000.0
