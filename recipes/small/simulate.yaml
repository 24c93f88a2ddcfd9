# A small version of the paper's dataset that runs on a 2-core laptop (well under 15 minutes).
simulation:
  seed: 0
  steps: 150
  splits: {train: 24, test: 8}
  shard_size: 4
  backend: condensed
scenario:
  n_agents_range: [6, 14]
sensing:
  sigma: 0.004
output_dir: datasets/small
trainer:
  devices: 1
tracking:
  run_name: small-oracle
