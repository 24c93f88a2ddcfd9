# The paper's dataset (Sec. IV-B): 300 training + 50 test funnel scenarios, 6-14 drones, 30 s each.
# 300 x 150 steps x ~10 drones = ~450,000 QP samples. Meant for a many-core or GPU machine:
#   swarmcast simulate --config recipes/paper/simulate.yaml --devices 16 --strategy ddp
simulation:
  seed: 0
  steps: 150
  splits: {train: 300, test: 50}
  shard_size: 5
  backend: condensed
sensing:
  sigma: 0.004
output_dir: ${cwd}/datasets/paper
tracking:
  experiment: swarmcast-simulate
  run_name: paper-oracle
# The paper's regime (docs/dmpc.md §6, §9): Poisson-disk starts spread over the whole start box
# (init: dart) and each drone's nearest up to 4 drones within a 5 m communication range.
scenario:
  n_agents_range: [6, 14]
  init: dart
channel:
  class_path: Ideal
  init_args: {neighbour_rule: nearest, comm_range: 5.0}
