# The "large" scenario family: the paper's funnel scaled for 50-150 drones (its outlook: "larger and
# denser swarms"). Same dynamics, DMPC weights and regime as the paper preset (Poisson-disk dart
# starts, nearest-4 neighbours within 5 m); the start box grows from 3 x 8 x 2 m to 4 x 12 x 4 m, the
# obstacles move out in y and the gap they leave widens from 0.6-1.2 m to 2-3 m so that a swarm of
# 150 fits through it, and the goal moves 6 m further so the swarm clears the funnel. Placement is
# checked before any simulation. Three named extensions make its oracle collision-free (measured in
# docs/dmpc.md §6.1; the paper's presets keep the paper's QP):
# - dmpc.collision_neighbours: sensed - each drone's QP also keeps safety rows against up to 8 drones
#   it senses within 3 m that are not among its 4 communication neighbours (constant-velocity
#   prediction); messages keep the paper's nearest-4-within-5-m rule;
# - scenario.goal_spread: 0.5 - each drone migrates to the goal plus half its start offset from the
#   swarm's start centroid, instead of 150 drones to one point (the collapse onto it collided);
# - dmpc.v_max: 1.0 m/s instead of 1.5 - a denser swarm flies slower (at 1.5 the overshoot past the
#   goal still collided once in some scenarios).
#   swarmcast simulate --config recipes/large/simulate.yaml --devices 2 --strategy ddp
simulation:
  seed: 0
  steps: 250
  splits: {train: 8, test: 4}
  shard_size: 2
  backend: condensed
sensing:
  sigma: 0.004
output_dir: ${cwd}/datasets/large
tracking:
  experiment: swarmcast-simulate
  run_name: large-oracle
scenario:
  n_agents_range: [50, 150]
  max_agents: 150
  init: dart
  start_box: [[0.0, -6.0, -2.0], [4.0, 6.0, 2.0]]
  obstacle_center_boxes:
    - [[13.0, 5.0, -2.0], [17.0, 6.0, 2.0]]
    - [[13.0, -6.0, -2.0], [17.0, -5.0, 2.0]]
  gap_range: [2.0, 3.0]
  goal: [24.0, 0.0, 0.0]
  goal_spread: 0.5
dmpc:
  v_max: 1.0
  collision_neighbours: sensed
  n_sensed: 8
  sensing_range: 3.0
channel:
  class_path: Ideal
  init_args: {neighbour_rule: nearest, comm_range: 5.0}
