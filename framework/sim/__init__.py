"""The simulator: funnel scenarios, geometry, drone dynamics, Bézier plans, the communication graph,
the batched TorchRL environment, metrics, rollouts and episode figures."""
