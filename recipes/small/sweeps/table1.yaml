# Table I: every row on the same test seeds, nominal channel (L = 24, 5 Hz, no loss, sigma 0.004 m).
# swarmcast sweep --config recipes/small/sweeps/table1.yaml
sweep: table1
preset: small
dataset: ${cwd}/datasets/small
split: test
scenarios_per_batch: 8
output_dir: ${cwd}/runs/eval/small
cells:
- label: DMPC
  reference: true
  predictor:
    class_path: Oracle
- label: CV
  recipe: ../cv.yaml
- label: LIA
  recipe: ../lia.yaml
- label: Y-Net
  recipe: ../ynet.yaml
- label: EG
  recipe: ../eg.yaml
- label: VAE
  recipe: ../vae.yaml
- label: EG + KKT
  recipe: ../eg_kkt.yaml
- label: VAE + EG
  recipe: ../vae_eg.yaml
- label: VAE + KKT
  recipe: ../vae_kkt.yaml
- label: VAE + EG + KKT
  recipe: ../vae_eg_kkt.yaml
