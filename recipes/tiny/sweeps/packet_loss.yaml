# Tables VII/VIII: VAE + EG + KKT under i.i.d. packet loss per directed link and step.
sweep: packet_loss
preset: tiny
dataset: ${cwd}/datasets/tiny
split: test
scenarios_per_batch: 1
output_dir: ${cwd}/runs/eval/tiny
defaults:
  row: VAE + EG + KKT
  recipe: ../vae_eg_kkt.yaml
cells:
- label: 1/4
  tags:
    p_loss: '0.25'
  channels:
  - class_path: Lossy
    init_args:
      p_loss: 0.25
- label: '0'
  tags:
    p_loss: '0.0'
