# Table I: every row on the same test seeds, nominal channel (L = 24, 5 Hz, no loss, sigma 0.004 m).
# swarmcast sweep --config recipes/paper/sweeps/table1.yaml
sweep: table1
preset: paper
dataset: datasets/paper
split: test
scenarios_per_batch: 10
output_dir: runs/eval/paper
cells:
- label: DMPC
  reference: true
  predictor:
    class_path: Oracle
- label: CV
  recipe: recipes/paper/cv.yaml
- label: LIA
  recipe: recipes/paper/lia.yaml
- label: Y-Net
  recipe: recipes/paper/ynet.yaml
- label: EG
  recipe: recipes/paper/eg.yaml
- label: VAE
  recipe: recipes/paper/vae.yaml
- label: EG + KKT
  recipe: recipes/paper/eg_kkt.yaml
- label: VAE + EG
  recipe: recipes/paper/vae_eg.yaml
- label: VAE + KKT
  recipe: recipes/paper/vae_kkt.yaml
- label: VAE + EG + KKT
  recipe: recipes/paper/vae_eg_kkt.yaml
