# VAE with latent size L = 42 (the compression sweep, Tables III/IV).
__base__: vae.yaml
trainer:
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      dirpath: ${cwd}/runs/checkpoints/paper/vae_L42
      filename: best
      monitor: val/loss
      mode: min
      save_last: true
      enable_version_counter: false  # a rerun replaces best.ckpt; nothing reads a stale one
model:
  predictor:
    class_path: VAE
    init_args:
      latent_dim: 42
      hidden: 128
