# Closed loop under a distance-dependent lossy radio (DistanceLoss: a link is lost with probability
# p_near + (p_far - p_near) min(1, d / radius)), on the test scenarios of datasets/tiny: the DMPC
# reference (every drone knows its neighbours' plans: the oracle) and the fusion trained by
# recipes/fusion_linear.yaml (swarmcast fit --config recipes/fusion_linear.yaml first: the cell
# loads its best.ckpt). In the closed loop each sender's plan is encoded by LinearCodec, the receiver
# decodes the latent with its age, and BayesFusion fuses only fresh messages (age <= fresh_age = 1),
# keeping the DampedVelocity prior for stale or lost ones. The last two cells fly the oracle, and the same
# fusion and channel, with the WideDMPC controller (DMPC with twice the safety radius) instead of the
# dataset's DMPC: on the oracle's exact plans its drones keep about twice as far apart at their closest.
#   swarmcast sweep --config recipes/sweep_distance_loss.yaml
# Results: runs/eval/example/cells/<cell hash>/summary.json, figures in runs/eval/example/distance_loss/report/,
# MLflow experiment swarmcast-eval under runs/.
sweep: distance_loss
preset: example
dataset: ${cwd}/datasets/tiny
split: test
scenarios_per_batch: 1
output_dir: ${cwd}/runs/eval/example
cells:
- label: DMPC
  reference: true
  predictor:
    class_path: Oracle
- label: fusion over DistanceLoss
  recipe: fusion_linear.yaml
  channels:
  - class_path: DistanceLoss
    init_args:
      p_far: 0.5
      radius: 4.0
- label: DMPC, WideDMPC
  predictor:
    class_path: Oracle
  controller:
    class_path: WideDMPC
    init_args:
      margin: 2.0
- label: fusion over DistanceLoss, WideDMPC
  recipe: fusion_linear.yaml
  channels:
  - class_path: DistanceLoss
    init_args:
      p_far: 0.5
      radius: 4.0
  controller:
    class_path: WideDMPC
    init_args:
      margin: 2.0
