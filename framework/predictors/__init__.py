"""The framework's side of predictors, below both training and evaluation: building one from a spec,
loading its trained weights (:mod:`~swarmcast.predictors.weights`), running it inside the closed loop
(:mod:`~swarmcast.predictors.closed_loop_predictor`) and replaying it over stored episodes
(:mod:`~swarmcast.predictors.replay`)."""
