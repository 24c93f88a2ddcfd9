# The tiny swarmcast preset flown with a 3 m radio (RangeLimited) instead of the Ideal channel:
#   swarmcast simulate --config recipes/simulate_range_limited.yaml
simulation:
  seed: 0
  steps: 150
  splits: {train: 2, test: 1}
  shard_size: 1
  backend: condensed
scenario:
  n_agents_range: [6, 8]
sensing:
  sigma: 0.004
channel:
  class_path: RangeLimited       # the entry-point name; swarmcast passes n_neighbours from dmpc
  init_args:
    radius: 3.0
output_dir: ${cwd}/datasets/tiny_range_limited
tracking:
  run_name: tiny-range-limited
