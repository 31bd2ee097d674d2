"""The DeepLO network (`deeplo.network.model`): shapes, start at the identity, azimuth wrapping, validity,
configuration, input channels, heads."""

from __future__ import annotations

import pytest
import torch

from deeplo.config.model import ModelConfig
from deeplo.network.model import DeepLO, FeatureNet, count_parameters
from tests.helpers.network import frames, norm_kinds

SMALL = ModelConfig(width=8, feature=64, hidden=32)


def test_outputs_translation_and_unit_quaternion_starting_near_identity():
    torch.manual_seed(0)
    model = DeepLO(ModelConfig()).eval()
    with torch.no_grad():
        t, q = model(*frames(height=52, width=720))
    assert t.shape == (2, 3) and q.shape == (2, 4)
    torch.testing.assert_close(q.norm(dim=1), torch.ones(2))
    assert t.abs().max() < 0.1  # metres
    assert (
        torch.rad2deg(2 * torch.acos(q[:, 0].abs().clamp(max=1))).max() < 3.0
    )  # rotation angle (random 10 m vertices: far busier input than a scan)


def test_paper_size_model_counts_parameters():
    model = DeepLO(ModelConfig())
    assert count_parameters(model) == sum(p.numel() for p in model.parameters())
    assert 1e6 < count_parameters(model) < 2e7
    deeper = DeepLO(ModelConfig(blocks=(2, 2, 2, 2)))
    assert count_parameters(deeper) > count_parameters(model)


def test_azimuth_padding_wraps_around():
    """A full-turn image rotated by the network's total stride gives the same pooled feature."""
    torch.manual_seed(0)
    x = torch.randn(1, 8, 13, 192)
    stride = 2 ** (1 + len(SMALL.blocks))
    wrapped = FeatureNet(8, SMALL).eval()
    with torch.no_grad():
        torch.testing.assert_close(wrapped(torch.roll(x, stride, dims=3)), wrapped(x), rtol=1e-4, atol=1e-5)
        flat = FeatureNet(8, ModelConfig(width=8, feature=64, hidden=32, wrap=False)).eval()
        flat.load_state_dict(wrapped.state_dict())
        assert not torch.allclose(flat(torch.roll(x, stride, dims=3)), flat(x), rtol=1e-4, atol=1e-5)


def test_validity_channels_see_empty_pixels():
    model = DeepLO(SMALL)
    vertex_in = 6 + 3 + 2 + len(model.shifts)  # both frames, their change, both validity masks, the column matches
    assert model.vertex_net.stem[0].in_channels == vertex_in
    assert (
        model.normal_net.stem[0].in_channels == 6 + 3 + 2 + vertex_in
    )  # split heads: NormalNet sees VertexNet's input too
    no_validity = DeepLO(ModelConfig(width=8, feature=64, hidden=32, validity=False))
    assert no_validity.normal_net.stem[0].in_channels == 9 + 9 + len(model.shifts)


def test_both_subnetworks_and_both_heads_get_gradients():
    model = DeepLO(SMALL)
    t, q = model(*frames())
    (t.sum() + q[:, 1:].sum()).backward()
    for name in ("vertex_net", "normal_net", "pose_net.translation", "pose_net.rotation"):
        grads = [p.grad for n, p in model.named_parameters() if n.startswith(name)]
        assert all(g is not None and torch.isfinite(g).all() for g in grads) and any(
            g.abs().sum() > 0 for g in grads
        ), name


def test_partial_field_of_view_without_wrapping_runs_on_any_width():
    model = DeepLO(ModelConfig(width=8, feature=64, hidden=32, wrap=False))
    t, q = model(*frames(batch=1, height=20, width=97))
    assert t.shape == (1, 3) and torch.isfinite(q).all()


def test_config_validation_and_round_trip():
    with pytest.raises(ValueError):
        ModelConfig(width=12, groups=8)
    config = ModelConfig(width=16, blocks=[2, 1, 1])
    assert config.blocks == (2, 1, 1)
    assert ModelConfig(**config.as_dict()) == config
    with pytest.raises(ValueError):
        ModelConfig(normal_norm="layer")


def test_normal_net_may_normalise_otherwise_than_vertex_net():
    model = DeepLO(ModelConfig(width=8, feature=64, hidden=32, norm="group", normal_norm="batch"))
    kinds = norm_kinds
    assert kinds(model.vertex_net) == {torch.nn.GroupNorm} and kinds(model.normal_net) == {torch.nn.BatchNorm2d}
    assert norm_kinds(DeepLO(SMALL)) == {torch.nn.BatchNorm2d}


def test_input_channels_follow_the_configuration():
    plain = DeepLO(
        ModelConfig(width=8, feature=64, hidden=32, difference=False, validity=False, match_columns=0, heads="shared")
    )  # the paper's network
    full = DeepLO(ModelConfig(width=8, feature=64, hidden=32, match_columns=4, match_step=2))
    assert plain.vertex_net.stem[0].in_channels == plain.normal_net.stem[0].in_channels == 6
    assert full.vertex_net.stem[0].in_channels == 11 + 5 and full.normal_net.stem[0].in_channels == 11 + 11 + 5
    shared = DeepLO(ModelConfig(width=8, feature=64, hidden=32, match_columns=4, match_step=2, heads="shared"))
    assert shared.normal_net.stem[0].in_channels == 11 and shared.vertex_net.stem[0].in_channels == 11 + 5
    for model in (plain, full):
        t, q = model(*frames())
        assert t.shape == (2, 3) and torch.isfinite(q).all()


def test_split_heads_train_each_subnetwork_for_one_head():
    """heads="split": only the translation trains VertexNet, only the rotation NormalNet (shared: both train both)."""
    model = DeepLO(ModelConfig(width=8, feature=64, hidden=32, heads="split"))
    assert model.normal_net.stem[0].in_channels == model.vertex_net.stem[0].in_channels + 11  # it sees every input
    for head, fed, unfed in (
        (lambda t, q: t.sum(), "vertex_net", "normal_net"),
        (lambda t, q: q[:, 1:].sum(), "normal_net", "vertex_net"),
    ):
        model.zero_grad(set_to_none=True)
        head(*model(*frames())).backward()
        grads = {n: p.grad for n, p in model.named_parameters()}
        assert any(g is not None and g.abs().sum() > 0 for n, g in grads.items() if n.startswith(fed)), fed
        assert all(g is None or g.abs().sum() == 0 for n, g in grads.items() if n.startswith(unfed)), unfed
    shared = DeepLO(ModelConfig(width=8, feature=64, hidden=32, heads="shared"))
    shared(*frames())[1][:, 1:].sum().backward()
    assert all(p.grad is not None for p in shared.vertex_net.parameters()) and shared.pose_net.rotation_trunk is None
    with pytest.raises(ValueError):
        ModelConfig(heads="both")


def test_align_turn_leaves_the_rotation_to_the_alignment_and_drops_normal_net():
    from dataclasses import replace

    from deeplo.geometry.rotations import matrix_to_quaternion
    from deeplo.io.catalog import recipe_model_config
    from deeplo.network.alignment import alignment

    config = replace(recipe_model_config("quick"), plane_step=False, width=8, feature=64, hidden=32)
    frame_t, frame_t1 = frames(height=52, width=720)
    expected = matrix_to_quaternion(alignment(frame_t, frame_t1, config)[1])
    for seed in (0, 1):
        torch.manual_seed(seed)
        model = DeepLO(config).eval()
        with torch.no_grad():
            torch.nn.init.normal_(model.pose_net.translation.weight)  # any weights: the rotation stays the maps'
            _, q = model(frame_t, frame_t1)
        torch.testing.assert_close(q * q[:, :1].sign(), expected, atol=1e-6, rtol=0)
    assert model.normal_net is None and model.pose_net.rotation is None
    assert count_parameters(model) < count_parameters(DeepLO(replace(config, align_turn=False))) / 1.5
    with pytest.raises(ValueError, match="--align-turn needs --align-level"):
        replace(config, align_level=False)
