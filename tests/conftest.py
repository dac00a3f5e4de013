import pytest

from infravla.sim.config import SimConfig

# Tiny images keep data-generation tests fast; the geometry and supervisor are unchanged.
TINY_SIM = SimConfig(cctv_size=24, onboard_size=16)


@pytest.fixture(scope="session")
def world():
    from infravla.sim.world import Warehouse

    w = Warehouse()
    yield w
    w.close()


@pytest.fixture(scope="session")
def tiny_world():
    from infravla.sim.world import Warehouse

    w = Warehouse(TINY_SIM)
    yield w
    w.close()
