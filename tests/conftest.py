import numpy as np
import pytest
import torch

torch.set_num_threads(1)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def creeping_policy():
    """Factory: a network whose every robot commands ``forward`` on both wheels, whatever it sees."""
    from bulletform.policy import FormationPolicy

    def make(forward: float = 0.03):
        model = FormationPolicy().eval()
        with torch.no_grad():
            model.head[-2].weight.zero_()
            model.head[-2].bias.fill_(float(np.arctanh(forward)))
        return model

    return make
