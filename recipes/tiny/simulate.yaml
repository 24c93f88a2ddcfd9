# CI-sized: a handful of short-swarm scenarios, full 30 s episodes (the swarm must reach the goal).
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
output_dir: datasets/tiny
tracking:
  run_name: tiny-oracle
