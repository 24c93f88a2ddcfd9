# VAE + EG + KKT: the fusion fine-tuned end to end with the KKT loss.
__base__: train_base.yaml
trainer:
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      dirpath: ${cwd}/runs/checkpoints/paper/vae_eg_kkt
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
    class_path: BayesFusion
    init_args:
      prior:
        class_path: EvolveGCN
        init_args:
          hidden: 128
      observation:
        class_path: VAE
        init_args:
          latent_dim: 24
          hidden: 128
      message_source: encode
      # Fine-tuning through the fusion would otherwise push sigma_EG up (so the fusion leans on the
      # VAE) and wreck the prior, which stale and lost messages leave alone (small: prior ADE 0.28 -> 0.99).
      detach_prior_std: true
  kkt_alpha: 1.0
  kkt_beta: 0.1  # chosen on validation (small): beta 1 degraded accuracy, 0.1 improved it (issue 3 note)
  init_from:
    prior: ${cwd}/runs/checkpoints/paper/eg/best.ckpt
    observation: ${cwd}/runs/checkpoints/paper/vae/best.ckpt
