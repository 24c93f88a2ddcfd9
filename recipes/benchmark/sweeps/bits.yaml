# Bandwidth in bits: every message number quantized to b bits (float32 = 32 bits unquantized). The
# oracle sends its 48 plan numbers relative to its own position (plus that position as 3 float32
# numbers); the VAE rows send their L = 24 latent numbers. Bits per second per link are tagged per cell.
sweep: bits
preset: benchmark
dataset: ${cwd}/datasets/benchmark
split: test
scenarios_per_batch: 32
# The first 32 of the 64 test scenarios: a learned 64-scenario cell takes 2-9 min here with two at
# once (docs/results/benchmark.md, "Cost"); Table I flies all 64.
max_scenarios: 32
output_dir: ${cwd}/runs/eval/benchmark
axis: bits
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
  - float32
points:
- label: float32
  reference: true
- label: 8 bits
  tags:
    bits: '8'
  bits: 8
- label: 2 bits
  tags:
    bits: '2'
  bits: 2
- label: 1 bits
  tags:
    bits: '1'
  bits: 1
