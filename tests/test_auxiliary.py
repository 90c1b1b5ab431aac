"""The auxiliary loss (``aux_loss_weight``): a linear layer on each robot's own CNN feature
regresses the teacher's action; it shapes the encoder only, resumes exactly and never ships."""

import json

import numpy as np
import pytest
import torch

from bulletform.learning.auxiliary import AuxiliaryHead, outputs, uses_aux
from bulletform.learning.batch import team_batch
from bulletform.learning.config import make_config
from bulletform.learning.dagger import action_loss
from bulletform.policy.checkpoint import load_policy
from bulletform.policy.model import FormationPolicy
from bulletform.policy.sparse_blocks import SparseTrainingForward
from tests.test_batch import _team
from tests.test_train import run


@pytest.mark.parametrize("sparse", [False, True])
def test_the_auxiliary_layer_reads_the_encoder_and_its_loss_reaches_only_the_encoder(sparse):
    torch.manual_seed(0)
    model = FormationPolicy()
    model.train()
    forward = SparseTrainingForward(model) if sparse else model
    rng = np.random.default_rng(1)
    teams = [_team(rng, 4), _team(rng, 6)]
    batch = team_batch(teams, [np.ones(4, bool), np.ones(6, bool)])
    aux = AuxiliaryHead(model.config.features, 1e-4, seed=3)
    pred, side = outputs(forward, model, batch, aux)
    # against the network's own forward pass and the layer on the plain encoder (batch-norm
    # in training mode: the same batch statistics)
    with torch.no_grad():
        torch.testing.assert_close(pred, model(batch.maps, batch.edge_index), atol=1e-4, rtol=0)
        torch.testing.assert_close(side, aux.layer(model.encoder(batch.maps)), atol=1e-4, rtol=0)
    action_loss(side, batch.target).backward()
    assert all(p.grad is None for p in model.gnn.parameters())
    assert all(p.grad is None for p in model.head.parameters())
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in aux.layer.parameters())
    assert sum(p.grad.abs().sum() for p in model.encoder.parameters() if p.grad is not None) > 0
    # without the layer: the network's output alone
    plain, none = outputs(forward, model, batch, None)
    assert none is None and plain.shape == (10, 2)


def test_the_layer_is_made_from_its_seed_and_leaves_the_global_draws_alone():
    torch.manual_seed(5)
    expected = torch.rand(3)
    torch.manual_seed(5)
    a = AuxiliaryHead(128, 1e-4, seed=9)
    assert torch.equal(torch.rand(3), expected)
    b = AuxiliaryHead(128, 1e-4, seed=9)
    assert torch.equal(a.layer.weight, b.layer.weight)
    assert not torch.equal(a.layer.weight, AuxiliaryHead(128, 1e-4, seed=10).layer.weight)


def test_uses_aux_sees_a_stage_weight_and_bad_weights_name_the_key():
    assert not uses_aux(make_config({}))
    assert uses_aux(make_config({"aux_loss_weight": 0.5}))
    staged = make_config({"episodes": 10, "stages": [{"start": 6, "aux_loss_weight": 0.3}]})
    assert uses_aux(staged)
    assert staged.at(5).aux_loss_weight == 0.0 and staged.at(6).aux_loss_weight == 0.3
    with pytest.raises(ValueError, match="aux_loss_weight"):
        make_config({"aux_loss_weight": -1.0})
    with pytest.raises(ValueError, match="aux_loss_weight"):
        make_config({"episodes": 10, "stages": [{"start": 6, "aux_loss_weight": -0.1}]})


@pytest.mark.slow
def test_an_auxiliary_run_resumes_identically_and_ships_the_plain_network(tmp_path):
    sets = ["aux_loss_weight=0.5"]  # as test_mirror_augment_trains_and_resumes_identically
    run(tmp_path / "a", 4, sets=sets)
    run(tmp_path / "b", 2, sets=sets)
    run(tmp_path / "b", 4, resume=True, sets=sets)
    run(tmp_path / "c", 4)
    ck = [torch.load(tmp_path / r / "checkpoint.pt", weights_only=True) for r in "abc"]
    for k in ck[0]["policy"]:
        assert torch.equal(ck[0]["policy"][k], ck[1]["policy"][k]), k
    for k in ck[0]["aux"]["layer"]:
        assert torch.equal(ck[0]["aux"]["layer"][k], ck[1]["aux"]["layer"][k]), k
    assert "aux" not in ck[2]  # a run without the loss has no layer
    assert not all(torch.equal(ck[0]["policy"][k], ck[2]["policy"][k]) for k in ck[0]["policy"])
    # the shipped file is the paper's network: it loads strictly, with no auxiliary weights
    policy = load_policy(tmp_path / "a" / "policy.pt")
    assert set(policy.models[0].state_dict()) == set(FormationPolicy().state_dict())
    history = json.loads(ck[0]["history"])
    assert (
        all(h["aux_loss"] > 0 for h in history if h["dataset_size"]) and "aux_loss" in history[-1]
    )
