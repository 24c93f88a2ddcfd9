# Independent packet loss per directed link and step, up to 7/8 (the paper's sweep stops at 1/2).
sweep: loss
preset: benchmark
dataset: ${cwd}/datasets/benchmark
split: test
scenarios_per_batch: 32
# The first 32 of the 64 test scenarios: a learned 64-scenario cell takes 2-9 min here with two at
# once (docs/results/benchmark.md, "Cost"); Table I flies all 64.
max_scenarios: 32
output_dir: ${cwd}/runs/eval/benchmark
axis: loss
control: Oracle (stale)
rows:
- label: Oracle (stale)
  predictor:
    class_path: Oracle
- label: VAE (hold)
  recipe: ../../small/vae.yaml
  message_policy: hold
- label: VAE + EG + KKT
  recipe: ../../small/vae_eg_kkt.yaml
- label: EG
  recipe: ../../small/eg.yaml
  only_points:
  - '0'
points:
- label: '0'
  reference: true
- label: 1/2
  tags:
    p_loss: '0.5'
  channels:
  - class_path: Lossy
    init_args:
      p_loss: 0.5
- label: 3/4
  tags:
    p_loss: '0.75'
  channels:
  - class_path: Lossy
    init_args:
      p_loss: 0.75
- label: 7/8
  tags:
    p_loss: '0.875'
  channels:
  - class_path: Lossy
    init_args:
      p_loss: 0.875
