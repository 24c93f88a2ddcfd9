"""swarmcast: control-aware trajectory prediction for DMPC drone swarms.

The stable API is re-exported here lazily (nothing heavy is imported until a name is used, so
``swarmcast --help`` imports neither lightning nor mlflow)::

    swarmcast.keys                 every TensorDict key (shapes, units)
    swarmcast.Predictor, MessagePredictor, FusedPredictor, Controller, Channel   the plugin contracts
    swarmcast.registry, instantiate, role_class                                  plugins by name
    swarmcast.SwarmEnv, ScenarioConfig, sample_scenarios, build_rollout, run_episodes   simulation
    swarmcast.solve, solve_soft, QPSolution, QPStatus                            batched QPs
    swarmcast.DMPCConfig, build_dmpc_qp, KKTLayer                                the DMPC problem
    swarmcast.load_episodes, FeatureConfig, build_features                       datasets and features

Example:
    >>> import swarmcast
    >>> swarmcast.keys.AGENT_POS
    ('agents', 'pos')
    >>> swarmcast.Predictor.__name__
    'Predictor'
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

#: Exported name -> (module, attribute); attribute None exports the module itself.
_EXPORTS: dict[str, tuple[str, str | None]] = {
    "keys": ("swarmcast.core.keys", None),
    "Predictor": ("swarmcast.core.contracts", "Predictor"),
    "MessagePredictor": ("swarmcast.core.contracts", "MessagePredictor"),
    "FusedPredictor": ("swarmcast.core.contracts", "FusedPredictor"),
    "Controller": ("swarmcast.core.contracts", "Controller"),
    "Channel": ("swarmcast.core.contracts", "Channel"),
    "registry": ("swarmcast.core.registry", "registry"),
    "instantiate": ("swarmcast.core.registry", "instantiate"),
    "role_class": ("swarmcast.core.registry", "role_class"),
    "SwarmEnv": ("swarmcast.sim.env", "SwarmEnv"),
    "ScenarioConfig": ("swarmcast.sim.scenario", "ScenarioConfig"),
    "sample_scenarios": ("swarmcast.sim.scenario", "sample_scenarios"),
    "build_rollout": ("swarmcast.sim.rollout", "build_rollout"),
    "run_episodes": ("swarmcast.sim.rollout", "run_episodes"),
    "solve": ("swarmcast.qp", "solve"),
    "solve_soft": ("swarmcast.qp", "solve_soft"),
    "QPSolution": ("swarmcast.qp", "QPSolution"),
    "QPStatus": ("swarmcast.qp", "QPStatus"),
    "DMPCConfig": ("swarmcast.dmpc.problem", "DMPCConfig"),
    "build_dmpc_qp": ("swarmcast.dmpc.problem", "build_dmpc_qp"),
    "KKTLayer": ("swarmcast.dmpc.kkt", "KKTLayer"),
    "load_episodes": ("swarmcast.data.shards", "load_episodes"),
    "FeatureConfig": ("swarmcast.data.features", "FeatureConfig"),
    "build_features": ("swarmcast.data.features", "build_features"),
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'swarmcast' has no attribute {name!r}")
    module, attr = _EXPORTS[name]
    imported = importlib.import_module(module)
    value = imported if attr is None else getattr(imported, attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
