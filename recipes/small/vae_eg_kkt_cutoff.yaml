# VAE + EG + KKT with the hard age cutoff (BayesFusion age_policy: cutoff): a message older than one
# step is dropped and EG alone predicts, as before the per-age covariance (docs/predictors.md §2.5).
# It flies vae_eg_kkt's weights (the checkpoint folder it inherits); reproduce never trains it, and
# `swarmcast fit` on it would retrain that folder.
__base__: vae_eg_kkt.yaml
model:
  predictor:
    class_path: BayesFusion
    init_args:
      age_policy: cutoff
