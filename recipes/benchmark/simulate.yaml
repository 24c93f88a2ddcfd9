# The benchmark's test set: 64 scenarios of 6-14 drones, sizes stratified (about 7 of each), flown by
# the weights of the small preset (trained on datasets/small). Same regime as the small preset: dart
# start, the nearest 4 within 5 m, sensing noise 0.004 m. Its first 8 scenario seeds are the small
# preset's 8 test seeds (sizes differ: here they are stratified).
__base__: ../small/simulate.yaml
simulation:
  splits: {train: 0, test: 64}
scenario:
  n_agents_draw: stratified
output_dir: ${cwd}/datasets/benchmark
tracking:
  run_name: benchmark-oracle
