# The compact regime (the framework's defaults before the paper regime; docs/dmpc.md §9 A4, A13):
# Bridson-compact starts (the swarm begins inside r_coh, so cohesion costs nothing) and neighbours
# ranked by their constant-velocity closest approach within 1.6 s, at any range.
#   swarmcast reproduce --preset paper --variant compact
__base__: ../../simulate.yaml
scenario:
  init: bridson_compact
channel:
  class_path: Ideal
  init_args: {neighbour_rule: closest_approach, comm_range: .inf, lookahead: 1.6}
output_dir: ${cwd}/datasets/paper-compact
tracking:
  run_name: paper-compact-oracle
