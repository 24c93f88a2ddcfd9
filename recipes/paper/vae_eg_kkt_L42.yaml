# VAE + EG + KKT with latent size L = 42 (the compression sweep, Tables III/IV).
__base__: vae_eg_kkt.yaml
trainer:
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      dirpath: ${cwd}/runs/checkpoints/paper/vae_eg_kkt_L42
      filename: best
      monitor: val/loss
      mode: min
      save_last: true
      enable_version_counter: false  # a rerun replaces best.ckpt; nothing reads a stale one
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
          latent_dim: 42
          hidden: 128
      message_source: encode
      detach_prior_std: true
  init_from:
    prior: ${cwd}/runs/checkpoints/paper/eg/best.ckpt
    observation: ${cwd}/runs/checkpoints/paper/vae_L42/best.ckpt
