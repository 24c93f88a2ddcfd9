# Tables III/IV: VAE + EG + KKT with latent size L (bandwidth); DMPC sends the full 48 numbers.
sweep: latent
preset: paper
dataset: ${cwd}/datasets/paper
split: test
scenarios_per_batch: 10
output_dir: ${cwd}/runs/eval/paper
defaults:
  row: VAE + EG + KKT
  recipe: ../vae_eg_kkt.yaml
cells:
- label: '6'
  tags:
    latent_dim: '6'
  recipe: ../vae_eg_kkt_L6.yaml
- label: '18'
  tags:
    latent_dim: '18'
  recipe: ../vae_eg_kkt_L18.yaml
- label: '24'
  tags:
    latent_dim: '24'
  recipe: ../vae_eg_kkt.yaml
- label: '30'
  tags:
    latent_dim: '30'
  recipe: ../vae_eg_kkt_L30.yaml
- label: '42'
  tags:
    latent_dim: '42'
  recipe: ../vae_eg_kkt_L42.yaml
- label: DMPC (48)
  reference: true
  row: DMPC
  recipe: null
  predictor:
    class_path: Oracle
