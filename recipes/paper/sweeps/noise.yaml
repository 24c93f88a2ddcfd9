# Tables IX/X: VAE + EG + KKT with sensing noise sigma (m) on every drone's position.
sweep: noise
preset: paper
dataset: ${cwd}/datasets/paper
split: test
scenarios_per_batch: 10
output_dir: ${cwd}/runs/eval/paper
defaults:
  row: VAE + EG + KKT
  recipe: ../vae_eg_kkt.yaml
cells:
- label: '0.032'
  noise: 0.032
- label: '0.024'
  noise: 0.024
- label: '0.016'
  noise: 0.016
- label: '0.008'
  noise: 0.008
- label: '0.004'
  noise: 0.004
