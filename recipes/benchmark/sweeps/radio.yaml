# A diagnostic, not part of `reproduce --preset benchmark`: what the paper's delivery rule costs the
# no-learning oracle under the ideal channel. "graph" (the default) delivers a message only on a
# communication link (a new neighbour has none until one arrives); "broadcast" is the earlier
# deviation (every drone hears every broadcast at any distance); and the same at a message every 8th step
# (compare with rate.yaml's point 8, graph delivery).
# The two "no sensing noise" points take the sensing noise away (graph and broadcast delivery): what
# the ideal-channel oracle's own collisions owe to the sensors.
# swarmcast sweep --config recipes/benchmark/sweeps/radio.yaml
sweep: radio
preset: benchmark
dataset: ${cwd}/datasets/benchmark
split: test
scenarios_per_batch: 32
# The first 32 of the 64 test scenarios: a learned 64-scenario cell takes 2-9 min here with two at
# once (docs/results/benchmark.md, "Cost"); Table I flies all 64.
max_scenarios: 32
output_dir: ${cwd}/runs/eval/benchmark
axis: delivery
control: Oracle (stale)
rows:
- label: Oracle (stale)
  predictor:
    class_path: Oracle
points:
- label: graph
  reference: true
- label: broadcast
  tags:
    delivery: broadcast
  channels:
  - class_path: Ideal
    init_args:
      delivery: broadcast
- label: broadcast, every 8th
  tags:
    delivery: broadcast
    period: '8'
  channels:
  - class_path: Periodic
    init_args:
      period: 8
      delivery: broadcast
- label: graph, no sensing noise
  tags:
    noise: '0'
  noise: 0.0
- label: broadcast, no sensing noise
  tags:
    delivery: broadcast
    noise: '0'
  noise: 0.0
  channels:
  - class_path: Ideal
    init_args:
      delivery: broadcast
