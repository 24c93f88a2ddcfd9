# Tables III/IV: VAE + EG + KKT with latent size L (bandwidth); DMPC sends the full 48 numbers.
sweep: latent
preset: tiny
dataset: ${cwd}/datasets/tiny
split: test
scenarios_per_batch: 1
output_dir: ${cwd}/runs/eval/tiny
defaults:
  row: VAE + EG + KKT
  recipe: ../vae_eg_kkt.yaml
cells:
- label: '6'
  tags:
    latent_dim: '6'
  recipe: ../vae_eg_kkt_L6.yaml
- label: '24'
  tags:
    latent_dim: '24'
  recipe: ../vae_eg_kkt.yaml
- label: DMPC (48)
  reference: true
  row: DMPC
  recipe: null
  predictor:
    class_path: Oracle
