# Latency: every message arrives 0, 2, 4 or 8 steps late (up to 1.6 s), with age 1 + delay (the issue asked for
# 0-4; 8 extends the axis in case the control row has not broken by 4).
sweep: delay
preset: benchmark
dataset: ${cwd}/datasets/benchmark
split: test
scenarios_per_batch: 32
# The first 32 of the 64 test scenarios: a learned 64-scenario cell takes 2-9 min here with two at
# once (docs/results/benchmark.md, "Cost"); Table I flies all 64.
max_scenarios: 32
output_dir: ${cwd}/runs/eval/benchmark
axis: delay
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
- label: '2'
  tags:
    delay: '2'
  channels:
  - class_path: Delay
    init_args:
      steps: 2
- label: '4'
  tags:
    delay: '4'
  channels:
  - class_path: Delay
    init_args:
      steps: 4
- label: '8'
  tags:
    delay: '8'
  channels:
  - class_path: Delay
    init_args:
      steps: 8
