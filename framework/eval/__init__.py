"""Closed-loop evaluation: predictors inside every drone's DMPC loop (``ClosedLoopEval``)."""
