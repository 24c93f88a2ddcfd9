# LIA (Zhu et al.): LSTM encoder-decoder with max-pooled interaction.
__base__: train_base.yaml
trainer:
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      dirpath: ${cwd}/runs/checkpoints/small/lia
      filename: best
      monitor: val/loss
      mode: min
      save_last: true
      enable_version_counter: false  # a rerun replaces best.ckpt; nothing reads a stale one
model:
  predictor:
    class_path: LIA
    init_args:
      hidden: 128
