# VAE + KKT: the VAE fine-tuned with the KKT loss.
__base__: train_base.yaml
trainer:
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      dirpath: ${cwd}/runs/checkpoints/tiny/vae_kkt
      filename: best
      monitor: val/loss
      mode: min
      save_last: true
      enable_version_counter: false  # a rerun replaces best.ckpt; nothing reads a stale one
data:
  kkt: true
  batch_size: 16
model:
  lr: 1.0e-4  # fine-tuning the trained row (as in the small preset)
  predictor:
    class_path: VAE
    init_args:
      latent_dim: 24
      hidden: 128
  kkt_alpha: 1.0
  kkt_beta: 0.1  # chosen on validation (small): beta 1 degraded accuracy, 0.1 improved it (issue 3 note)
  init_from: ${cwd}/runs/checkpoints/tiny/vae/best.ckpt
