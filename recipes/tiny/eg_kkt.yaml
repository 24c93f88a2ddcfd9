# EG + KKT: EvolveGCN fine-tuned with the KKT loss (tiny: a few batches, from scratch if no init_from).
__base__: eg.yaml
model:
  kkt_alpha: 1.0
  kkt_beta: 1.0
  kkt_backend: condensed
data:
  kkt: true
  batch_size: 16
