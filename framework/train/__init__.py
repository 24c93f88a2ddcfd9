"""Training predictors with Lightning: ``PredictionTask``, the loss helpers and the ``fit`` CLI."""
