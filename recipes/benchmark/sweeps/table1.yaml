# Table I on the benchmark's 64 stratified test scenarios (the small preset's weights), nominal
# channel. The control row is the DMPC oracle itself (the ideal channel's fresh plans).
sweep: table1
preset: benchmark
dataset: datasets/benchmark
split: test
scenarios_per_batch: 32
output_dir: runs/eval/benchmark
control: DMPC
axis: table1
rows:
- label: DMPC
  predictor: {class_path: Oracle}
- {label: CV, recipe: recipes/small/cv.yaml}
- {label: LIA, recipe: recipes/small/lia.yaml}
- {label: Y-Net, recipe: recipes/small/ynet.yaml}
- {label: EG, recipe: recipes/small/eg.yaml}
- {label: VAE, recipe: recipes/small/vae.yaml}
- {label: EG + KKT, recipe: recipes/small/eg_kkt.yaml}
- {label: VAE + EG, recipe: recipes/small/vae_eg.yaml}
- {label: VAE + KKT, recipe: recipes/small/vae_kkt.yaml}
- {label: VAE + EG + KKT, recipe: recipes/small/vae_eg_kkt.yaml}
- {label: VAE + EG + KKT (cutoff), recipe: recipes/small/vae_eg_kkt_cutoff.yaml}
points:
- {label: '', reference: true}
