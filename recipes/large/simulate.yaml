# The "large" scenario family: the paper's funnel scaled for 50-150 drones (its outlook: "larger and
# denser swarms"). Same dynamics, DMPC weights and regime as the paper preset (Poisson-disk dart
# starts, nearest-4 neighbours within 5 m); the start box grows from 3 x 8 x 2 m to 4 x 12 x 4 m, the
# obstacles move out in y and the gap they leave widens from 0.6-1.2 m to 2-3 m so that a swarm of
# 150 fits through it, and the goal moves 6 m further so the swarm clears the funnel. Placement is
# checked before any simulation. One named extension (docs/dmpc.md §6.1): each drone's QP also keeps
# safety rows against up to 8 drones it senses within 3 m that are not among its 4 communication
# neighbours (constant-velocity prediction); messages keep the paper's nearest-4-within-5-m rule. In
# a crowd of 50+ drones the pairs that collide under the paper's rule enter each other's nearest 4
# only 1-3 steps before contact, too late for the 1 m/s^2 bound. Not yet collision-free: crowding at the
# gap and past the goal remains (measured counts in docs/dmpc.md §6.1):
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
dmpc:
  collision_neighbours: sensed
  n_sensed: 8
  sensing_range: 3.0
channel:
  class_path: Ideal
  init_args: {neighbour_rule: nearest, comm_range: 5.0}
