# Table I on the benchmark's 64 stratified test scenarios (the small preset's weights), nominal
# channel. The control row is the DMPC oracle itself (the ideal channel's fresh plans).
# Y-Net is not flown here: one 64-scenario Y-Net cell takes about an hour on this 2-core machine
# (11.8 s per step of 32 scenarios, measured); it is in the small preset's Table I.
sweep: table1
preset: benchmark
dataset: ${cwd}/datasets/benchmark
split: test
scenarios_per_batch: 32
output_dir: ${cwd}/runs/eval/benchmark
control: DMPC
axis: table1
rows:
- label: DMPC
  predictor: {class_path: Oracle}
- {label: CV, recipe: ../../small/cv.yaml}
- {label: LIA, recipe: ../../small/lia.yaml}
- {label: EG, recipe: ../../small/eg.yaml}
- {label: VAE, recipe: ../../small/vae.yaml}
- {label: EG + KKT, recipe: ../../small/eg_kkt.yaml}
- {label: VAE + EG, recipe: ../../small/vae_eg.yaml}
- {label: VAE + KKT, recipe: ../../small/vae_kkt.yaml}
- {label: VAE + EG + KKT, recipe: ../../small/vae_eg_kkt.yaml}
- {label: VAE + EG + KKT (cutoff), recipe: ../../small/vae_eg_kkt_cutoff.yaml}
points:
- {label: '', reference: true}
