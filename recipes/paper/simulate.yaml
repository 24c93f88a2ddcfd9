# The paper's dataset (Sec. IV-B): 300 training + 50 test funnel scenarios, 6-14 drones, 30 s each.
# 300 x 150 steps x ~10 drones = ~450,000 QP samples. Meant for a many-core or GPU machine:
#   swarmcast simulate --config recipes/paper/simulate.yaml --devices 16 --strategy ddp
simulation:
  seed: 0
  steps: 150
  splits: {train: 300, test: 50}
  shard_size: 5
  backend: condensed
scenario:
  n_agents_range: [6, 14]
  init: bridson_compact
sensing:
  sigma: 0.004
channel: {class_path: Ideal}
predictor: {class_path: Oracle}
output_dir: datasets/paper
tracking:
  experiment: swarmcast-simulate
  run_name: paper-oracle
