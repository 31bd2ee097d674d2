"""Folding batch norms into the convolutions (`deeplo.network.fusion`)."""

from __future__ import annotations

import torch

from deeplo.config.model import ModelConfig
from deeplo.network.fusion import fold_batch_norms
from deeplo.network.model import DeepLO
from tests.helpers.network import frames, norm_kinds


def test_folded_batch_norms_give_the_networks_own_outputs():
    torch.manual_seed(0)
    model = DeepLO(ModelConfig(width=8, feature=64, hidden=32, norm="batch", normal_norm="group"))
    for module in model.modules():  # statistics and affine parameters far from a fresh BatchNorm's
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-1, 1), module.running_var.uniform_(0.2, 3)
            module.weight.data.uniform_(0.5, 2), module.bias.data.uniform_(-1, 1)
    model.eval()
    folded = fold_batch_norms(model)
    assert norm_kinds(folded.vertex_net) == set() and norm_kinds(folded.normal_net) == {torch.nn.GroupNorm}
    assert norm_kinds(model.vertex_net) == {torch.nn.BatchNorm2d}  # the model itself is left as it was
    with torch.no_grad():
        (t, q), (t_folded, q_folded) = model(*frames()), folded(*frames())
    assert t.abs().max() > 1e-3  # a motion, not the fresh heads' zeros
    torch.testing.assert_close(t_folded, t, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(q_folded, q, rtol=1e-4, atol=1e-6)
