# VAE + KKT: the VAE fine-tuned with the KKT loss.
__base__: train_base.yaml
trainer:
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      dirpath: ${cwd}/runs/checkpoints/paper/vae_kkt
      filename: best
      monitor: val/loss
      mode: min
      save_last: true
      enable_version_counter: false  # a rerun replaces best.ckpt; nothing reads a stale one
  max_epochs: 5
data:
  kkt: true
  batch_size: 256
  max_samples: 20000
model:
  predictor:
    class_path: VAE
    init_args:
      latent_dim: 24
      hidden: 128
  kkt_alpha: 1.0
  kkt_beta: 0.1  # chosen on validation (small): beta 1 degraded accuracy, 0.1 improved it (issue 3 note)
  init_from: ${cwd}/runs/checkpoints/paper/vae/best.ckpt
