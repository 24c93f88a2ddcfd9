# Bursty loss (Gilbert-Elliott, loss 1 in the Bad state, 0 in the Good one) at equal mean loss 1/2
# with mean bursts of 1, 5 and 10 steps: pi_bad = p_gb / (p_gb + p_bg) = 1/2, so p_gb = p_bg = 1/burst
# (burst 1 alternates delivered and lost steps); i.i.d. loss 1/2 (mean burst 2) beside them.
sweep: burst
preset: benchmark
dataset: ${cwd}/datasets/benchmark
split: test
scenarios_per_batch: 32
# The first 32 of the 64 test scenarios: a learned 64-scenario cell takes 2-9 min here with two at
# once (docs/results/benchmark.md, "Cost"); Table I flies all 64.
max_scenarios: 32
output_dir: ${cwd}/runs/eval/benchmark
axis: burst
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
  - none
points:
- label: none
  reference: true
- label: '1'
  tags:
    burst: '1'
  channels:
  - class_path: GilbertElliott
    init_args:
      p_good_to_bad: 1.0
      p_bad_to_good: 1.0
- label: '5'
  tags:
    burst: '5'
  channels:
  - class_path: GilbertElliott
    init_args:
      p_good_to_bad: 0.2
      p_bad_to_good: 0.2
- label: '10'
  tags:
    burst: '10'
  channels:
  - class_path: GilbertElliott
    init_args:
      p_good_to_bad: 0.1
      p_bad_to_good: 0.1
- label: iid 1/2
  tags:
    burst: iid
  channels:
  - class_path: Lossy
    init_args:
      p_loss: 0.5
