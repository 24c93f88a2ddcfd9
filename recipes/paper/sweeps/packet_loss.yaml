# Tables VII/VIII: VAE + EG + KKT under i.i.d. packet loss per directed link and step.
sweep: packet_loss
preset: paper
dataset: ${cwd}/datasets/paper
split: test
scenarios_per_batch: 10
output_dir: ${cwd}/runs/eval/paper
defaults:
  row: VAE + EG + KKT
  recipe: ../vae_eg_kkt.yaml
cells:
- label: 1/2
  tags:
    p_loss: '0.5'
  channels:
  - class_path: Lossy
    init_args:
      p_loss: 0.5
- label: 1/4
  tags:
    p_loss: '0.25'
  channels:
  - class_path: Lossy
    init_args:
      p_loss: 0.25
- label: 1/8
  tags:
    p_loss: '0.125'
  channels:
  - class_path: Lossy
    init_args:
      p_loss: 0.125
- label: 1/16
  tags:
    p_loss: '0.0625'
  channels:
  - class_path: Lossy
    init_args:
      p_loss: 0.0625
- label: '0'
  tags:
    p_loss: '0.0'
