# Tables IX/X: VAE + EG + KKT with sensing noise sigma (m) on every drone's position.
sweep: noise
preset: tiny
dataset: ${cwd}/datasets/tiny
split: test
scenarios_per_batch: 1
output_dir: ${cwd}/runs/eval/tiny
defaults:
  row: VAE + EG + KKT
  recipe: ../vae_eg_kkt.yaml
cells:
- label: '0.016'
  noise: 0.016
- label: '0.004'
  noise: 0.004
