"""One contract test over every registered plugin of each kind (first-party and third-party alike)."""

import pytest

from swarmcast.core.registry import KINDS, registry
from swarmcast.testing import CHECKS

RECORDS = [(kind, record.name) for kind in KINDS for record in registry(kind).records()]


def test_first_party_plugins_are_registered():
    names = {name for _, name in RECORDS}
    assert {"DMPC", "Oracle", "ConstantVelocity", "Ideal", "MeasurementNoise"} <= names


@pytest.mark.parametrize(("kind", "name"), RECORDS, ids=[f"{k}:{n}" for k, n in RECORDS])
def test_plugin_contract(kind, name):
    cls = registry(kind).get(name)  # a broken plugin fails here, with its entry point and error
    assert cls.__name__ == name
    CHECKS[kind](cls)
