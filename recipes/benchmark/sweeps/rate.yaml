# Message rate down to every 16th step (5, 1.25, 0.63, 0.31 Hz), past the breaking point of the control row:
# the oracle keeping the last received plan, re-aligned by its age (no learning). Rows: that control, the
# VAE decoding and holding its last message, the paper's VAE + EG + KKT, and EG (no messages: flown once).
sweep: rate
preset: benchmark
dataset: ${cwd}/datasets/benchmark
split: test
scenarios_per_batch: 32
# The first 32 of the 64 test scenarios: a learned 64-scenario cell takes 2-9 min here with two at
# once (docs/results/benchmark.md, "Cost"); Table I flies all 64.
max_scenarios: 32
output_dir: ${cwd}/runs/eval/benchmark
axis: rate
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
  - '1'
points:
- label: '1'
  reference: true
- label: '4'
  tags:
    period: '4'
  channels:
  - class_path: Periodic
    init_args:
      period: 4
- label: '8'
  tags:
    period: '8'
  channels:
  - class_path: Periodic
    init_args:
      period: 8
- label: '16'
  tags:
    period: '16'
  channels:
  - class_path: Periodic
    init_args:
      period: 16
