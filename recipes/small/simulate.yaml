# A small version of the paper's dataset that runs on a 2-core laptop (well under 15 minutes).
simulation:
  seed: 0
  steps: 150
  splits: {train: 24, test: 8}
  shard_size: 4
  backend: condensed
sensing:
  sigma: 0.004
output_dir: ${cwd}/datasets/small
trainer:
  devices: 1
tracking:
  run_name: small-oracle
# The paper's regime (docs/dmpc.md §6, §9): Poisson-disk starts spread over the whole start box
# (init: dart) and each drone's nearest up to 4 drones within a 5 m communication range.
scenario:
  n_agents_range: [6, 14]
  init: dart
channel:
  class_path: Ideal
  init_args: {neighbour_rule: nearest, comm_range: 5.0}
