# Table I: every row on the same test seeds, nominal channel (L = 24, 5 Hz, no loss, sigma 0.004 m).
# swarmcast sweep --config recipes/small/sweeps/table1.yaml
sweep: table1
preset: small
dataset: datasets/small
split: test
scenarios_per_batch: 8
output_dir: runs/eval/small
cells:
- label: DMPC
  reference: true
  predictor:
    class_path: Oracle
- label: CV
  recipe: recipes/small/cv.yaml
- label: LIA
  recipe: recipes/small/lia.yaml
- label: Y-Net
  recipe: recipes/small/ynet.yaml
- label: EG
  recipe: recipes/small/eg.yaml
- label: VAE
  recipe: recipes/small/vae.yaml
- label: EG + KKT
  recipe: recipes/small/eg_kkt.yaml
- label: VAE + EG
  recipe: recipes/small/vae_eg.yaml
- label: VAE + KKT
  recipe: recipes/small/vae_kkt.yaml
- label: VAE + EG + KKT
  recipe: recipes/small/vae_eg_kkt.yaml
