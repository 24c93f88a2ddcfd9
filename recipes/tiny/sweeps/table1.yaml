# Table I: every row on the same test seeds, nominal channel (L = 24, 5 Hz, no loss, sigma 0.004 m).
# swarmcast sweep --config recipes/tiny/sweeps/table1.yaml
sweep: table1
preset: tiny
dataset: datasets/tiny
split: test
scenarios_per_batch: 1
output_dir: runs/eval/tiny
cells:
- label: DMPC
  reference: true
  predictor:
    class_path: Oracle
- label: CV
  recipe: recipes/tiny/cv.yaml
- label: LIA
  recipe: recipes/tiny/lia.yaml
- label: Y-Net
  recipe: recipes/tiny/ynet.yaml
- label: EG
  recipe: recipes/tiny/eg.yaml
- label: VAE
  recipe: recipes/tiny/vae.yaml
- label: EG + KKT
  recipe: recipes/tiny/eg_kkt.yaml
- label: VAE + EG
  recipe: recipes/tiny/vae_eg.yaml
- label: VAE + KKT
  recipe: recipes/tiny/vae_kkt.yaml
- label: VAE + EG + KKT
  recipe: recipes/tiny/vae_eg_kkt.yaml
