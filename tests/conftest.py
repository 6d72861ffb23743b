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
