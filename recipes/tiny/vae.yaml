# VAE (L = 24): compressed messages decoded on the receiver.
__base__: train_base.yaml
trainer:
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      dirpath: ${cwd}/runs/checkpoints/tiny/vae
      filename: best
      monitor: val/loss
      mode: min
      save_last: true
      enable_version_counter: false  # a rerun replaces best.ckpt; nothing reads a stale one
  # The message rows must fly the tiny test scenario like the oracle (make demo): the VAE is cheap,
  # so it sees every sample for 25 epochs (≈ 1 min on one core; test ADE ≈ 0.08 m).
  max_epochs: 25
  limit_train_batches: 1.0
  limit_val_batches: 1.0
data:
  batch_size: 128
  max_samples: null
model:
  lr: 1.0e-3
  predictor:
    class_path: VAE
    init_args:
      latent_dim: 24
      hidden: 128
