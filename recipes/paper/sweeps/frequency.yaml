# Tables V/VI: VAE + EG + KKT with a message every 4, 2 or 1 steps (1.25, 2.5, 5 Hz).
sweep: frequency
preset: paper
dataset: ${cwd}/datasets/paper
split: test
scenarios_per_batch: 10
output_dir: ${cwd}/runs/eval/paper
defaults:
  row: VAE + EG + KKT
  recipe: ../vae_eg_kkt.yaml
cells:
- label: '1.25'
  tags:
    period: '4'
  channels:
  - class_path: Periodic
    init_args:
      period: 4
- label: '2.5'
  tags:
    period: '2'
  channels:
  - class_path: Periodic
    init_args:
      period: 2
- label: '5'
  tags:
    period: '1'
