# VAE + EG (Bayesian): EG prior fused with the VAE observation (MAP); the two are trained separately (eg, vae) and fused at test time: swarmcast test --config this.
# Offline evaluation: every target's message is encoded from its plan (a fresh message each step, 5 Hz).
__base__: train_base.yaml
trainer:
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      dirpath: ${cwd}/runs/checkpoints/small/vae_eg
      filename: best
      monitor: val/loss
      mode: min
      save_last: true
      enable_version_counter: false  # a rerun replaces best.ckpt; nothing reads a stale one
  - class_path: swarmcast.train.replay.ReplayPreviousPredictions
    init_args:
      start_epoch: 0  # max_epochs 0: only the offline test replays (its inputs are the closed loop's)
  max_epochs: 0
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
  init_from:
    prior: ${cwd}/runs/checkpoints/small/eg/best.ckpt
    observation: ${cwd}/runs/checkpoints/small/vae/best.ckpt
