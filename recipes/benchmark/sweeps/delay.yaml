# Latency: every message arrives 0-4 steps late (0-0.8 s), with age 1 + delay.
sweep: delay
preset: benchmark
dataset: datasets/benchmark
split: test
scenarios_per_batch: 32
output_dir: runs/eval/benchmark
axis: delay
control: Oracle (stale)
rows:
- label: Oracle (stale)
  predictor:
    class_path: Oracle
- label: VAE (hold)
  recipe: recipes/small/vae.yaml
  message_policy: hold
- label: VAE + EG + KKT
  recipe: recipes/small/vae_eg_kkt.yaml
- label: VAE + EG + KKT (cutoff)
  recipe: recipes/small/vae_eg_kkt_cutoff.yaml
- label: EG
  recipe: recipes/small/eg.yaml
  only_points:
  - '0'
points:
- label: '0'
  reference: true
- label: '1'
  tags:
    delay: '1'
  channels:
  - class_path: Delay
    init_args:
      steps: 1
- label: '2'
  tags:
    delay: '2'
  channels:
  - class_path: Delay
    init_args:
      steps: 2
- label: '3'
  tags:
    delay: '3'
  channels:
  - class_path: Delay
    init_args:
      steps: 3
- label: '4'
  tags:
    delay: '4'
  channels:
  - class_path: Delay
    init_args:
      steps: 4
