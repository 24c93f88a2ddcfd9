# VAE (L = 24): compressed messages decoded on the receiver.
__base__: train_base.yaml
trainer:
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      dirpath: ${cwd}/runs/checkpoints/paper/vae
      filename: best
      monitor: val/loss
      mode: min
      save_last: true
      enable_version_counter: false  # a rerun replaces best.ckpt; nothing reads a stale one
model:
  predictor:
    class_path: VAE
    init_args:
      latent_dim: 24
      hidden: 128
