"""The DMPC problem of the paper (the per-drone QP built for every drone at once) and the KKT layer
that differentiates a neighbour's QP for training (``docs/dmpc.md``)."""
