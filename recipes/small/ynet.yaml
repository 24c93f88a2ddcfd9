# Y-Net extended to 3-D (docs/predictors.md §2.2), sized for this 2-core CPU: the spec's channels
# (3,285,802 parameters) on a coarser 8×16×16 grid of 0.6 m voxels, one epoch on a 5,000-sample
# subsample, batch 32, lr 1e-3 (as the other small recipes). Heatmap BCE only (YNet3D weighs its l2 term 0, as the
# reference). Measured on 1 thread: ≈0.05 s per training sample, ≈0.018 s per evaluated sample; the
# whole `swarmcast fit` (setup, sanity check, 157 steps, 1,400 validation samples) took 4 min 39 s
# wall (182 s of CPU: the shared box gave it 2/3 of a core), `swarmcast test` 75 s
# (test ADE 0.69 m, 0.30 m at step 1, 1.57 m at step 16).
# The box is shifted 1.2 m along +x and enlarged (x ∈ [-3.6, 6.0], y ∈ [-4.8, 4.8], z ∈ [-2.4, 2.4] m
# around p̂_j(k)): the simulated plans reach ≈5.3 m ahead and ≈3 m behind in 16 steps, so the
# spec's centred ±3.2 m box would clamp 20% of the future points (ADE floor 0.20 m, 0.84 m at step 16).
__base__: train_base.yaml
trainer:
  max_epochs: 1
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      dirpath: ${cwd}/runs/checkpoints/small/ynet
      filename: best
      monitor: val/ade  # the BCE is no position error
      mode: min
      save_last: true
      enable_version_counter: false  # a rerun replaces best.ckpt; nothing reads a stale one
model:
  predictor:
    class_path: YNet3D
    init_args:
      grid: [8, 16, 16]
      voxel: 0.6
      box_offset: [1.2, 0.0, 0.0]
      encoder_channels: [16, 32, 32, 64]
      decoder_channels: [64, 32, 32, 16]
      loss_scale: 1000.0
data:
  batch_size: 32
  max_samples: 5000
