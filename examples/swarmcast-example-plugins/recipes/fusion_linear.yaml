# Train a fusion of two plugins end to end: the DampedVelocity sensing prior (probabilistic: its
# calibrated RMSE is the prior's std) fused by BayesFusion with the LinearCodec message predictor
# (a linear autoencoder: 12 numbers on the radio instead of a 48-number plan). With
# message_source: encode every sample's message is encoded from the sender's plan in the same forward,
# so the L2 loss of the fused prediction reaches the encoder; after every validation epoch both
# children calibrate their std on their own predictions. On any swarmcast dataset (here the tiny
# preset: swarmcast simulate --config recipes/tiny/simulate.yaml in a swarmcast checkout).
#   swarmcast fit  --config recipes/fusion_linear.yaml
#   swarmcast test --config recipes/fusion_linear.yaml --ckpt_path runs/checkpoints/fusion_linear/best.ckpt
# Closed loop (messages over a distance-dependent lossy radio): recipes/sweep_distance_loss.yaml.
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 2
  limit_train_batches: 20
  limit_val_batches: 10
  log_every_n_steps: 10
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      dirpath: ${cwd}/runs/checkpoints/fusion_linear
      filename: best
      monitor: val/loss
      mode: min
      save_last: true
model:
  predictor:
    class_path: BayesFusion            # first party; its children are the example's plugins
    init_args:
      prior:
        class_path: DampedVelocity     # entry-point names, resolved through the plugin registry
      observation:
        class_path: LinearCodec
        init_args:
          latent_dim: 12
      message_source: encode           # training: encode every message in the same forward (fresh)
  lr: 1.0e-2
data:
  dataset: ${cwd}/datasets/tiny
  batch_size: 64
  successful_only: false
