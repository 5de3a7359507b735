import pytest

from erra_hub.sim.world import World


@pytest.fixture
def world():
    w = World()
    yield w
    w.close()
