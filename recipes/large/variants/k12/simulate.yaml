# The large family with each drone's QP constraining its nearest 12 neighbours instead of the paper's
# 4 (docs/dmpc.md §6.1): in a crowd of 56+ drones, drones that are not among each other's nearest 4
# collide; measured on one 56-drone scenario over 250 steps: 90 collision pair-steps with 4, 41 with
# 8, 3 with 12. Not enough at 150 drones: 244 on one scenario (500 with 4). Kept as the comparison
# with the family's fix, so it constrains its communication neighbours only (no sensed rows). It
# inherits the family's goal_spread and v_max; the counts above were measured before those.
__base__: ../../simulate.yaml
dmpc:
  n_neighbours: 12
  collision_neighbours: comm
output_dir: ${cwd}/datasets/large-k12
tracking:
  experiment: swarmcast-simulate
  run_name: large-k12-oracle
