"""Shared test fixtures."""
from __future__ import annotations

import pytest


@pytest.fixture
def one_torch_thread():
    """Tiny networks: intra-op threading only adds overhead (and stalls on a busy box)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def cross(tmp_path_factory):
    """The 4-way cross (signalized and priority variants, 8 routes at 0.08 veh/s), built
    once per session; a module that needs another demand defines its own ``cross``."""
    import nets

    return nets.cross_scenario(tmp_path_factory.mktemp("cross"))


@pytest.fixture(scope="session")
def road(tmp_path_factory):
    """A straight 4 x 500 m road at 20 m/s with one route at 0.2 veh/s (car following)."""
    import nets
    from narl_highway.scenario import Scenario

    net = nets.straight_road(tmp_path_factory.mktemp("road"), segments=4, length=500.0, speed=20.0)
    return Scenario.from_net(net, nets.single_route_demand([["A0B0", "B0C0", "C0D0", "D0E0"]], rate=0.2))
