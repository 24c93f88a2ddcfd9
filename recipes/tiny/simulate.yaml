# CI-sized: a handful of short-swarm scenarios, full 30 s episodes (the swarm must reach the goal).
simulation:
  seed: 0
  steps: 150
  splits: {train: 2, test: 1}
  shard_size: 1
  backend: condensed
sensing:
  sigma: 0.004
output_dir: ${cwd}/datasets/tiny
tracking:
  run_name: tiny-oracle
# The paper's regime (docs/dmpc.md §6, §9): Poisson-disk starts spread over the whole start box
# (init: dart) and each drone's nearest up to 4 drones within a 5 m communication range.
scenario:
  n_agents_range: [6, 8]
  init: dart
channel:
  class_path: Ideal
  init_args: {neighbour_rule: nearest, comm_range: 5.0}
