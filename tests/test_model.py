"""The DeepLO network: shapes, start at the identity, azimuth wrapping, validity, configuration."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from deeplo.maps.scan import scan_maps
from deeplo.network.alignment import (
    FarPoints,
    MotionAlignment,
    best_motion,
    best_shifts,
    column_matches,
    moved_matches,
    whole_column_matches,
)
from deeplo.network.fusion import fold_batch_norms
from deeplo.network.model import DeepLO, FeatureNet, ModelConfig, count_parameters
from deeplo.synth.kitti import simulate_hdl64
from deeplo.synth.scene import build_street

SMALL = ModelConfig(width=8, feature=64, hidden=32)


def frames(batch: int = 2, height: int = 13, width: int = 180, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(2):
        vertex = torch.randn(batch, 3, height, width, generator=g) * 10
        normal = torch.nn.functional.normalize(torch.randn(batch, 3, height, width, generator=g), dim=1)
        empty = torch.rand(batch, 1, height, width, generator=g) < 0.2
        out.append(torch.cat([vertex, normal], dim=1).masked_fill(empty, 0.0))
    return out[0], out[1]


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


def _norm_kinds(net: torch.nn.Module) -> set[type]:
    return {type(m) for m in net.modules() if isinstance(m, (torch.nn.BatchNorm2d, torch.nn.GroupNorm))}


def test_normal_net_may_normalise_otherwise_than_vertex_net():
    model = DeepLO(ModelConfig(width=8, feature=64, hidden=32, norm="group", normal_norm="batch"))
    kinds = _norm_kinds
    assert kinds(model.vertex_net) == {torch.nn.GroupNorm} and kinds(model.normal_net) == {torch.nn.BatchNorm2d}
    assert _norm_kinds(DeepLO(SMALL)) == {torch.nn.BatchNorm2d}


def test_column_matches_peak_at_the_turn_of_the_sensor():
    """Content moved by +4 columns (the sensor turned left by 2 deg) matches best at shift +4, only where both hold a
    point."""
    range_t = torch.rand(1, 13, 180, generator=torch.Generator().manual_seed(0)) * 30 + 2
    range_t[0, :, :10] = 0.0  # empty pixels
    range_t1 = torch.roll(range_t, 4, dims=-1)
    shifts = tuple(range(-8, 9, 2))
    matches = column_matches(range_t, range_t1, shifts, tolerance=0.02)
    assert matches.shape == (1, len(shifts), 13, 180)
    assert shifts[int(matches.mean(dim=(0, 2, 3)).argmax())] == 4
    assert (matches[:, :, :, :10] == 0).all() and matches.max() <= 1.0


def test_far_alignment_reads_the_turn_where_near_walls_slide():
    """Near walls beside the car (5-6 m, two thirds of the image) slide by +5 columns, the far scene ahead and
    behind (30-60 m) turns by -2: every pixel alike picks the slide, ``far`` the turn."""
    width, turn, slide = 720, -2, 5
    generator = torch.Generator().manual_seed(0)
    columns = torch.arange(width)
    beside = ((columns >= 60) & (columns < 300)) | (
        (columns >= 420) & (columns < 660)
    )  # azimuth 30-150 deg either side
    range_t = torch.where(beside, 5.0, 30.0) + torch.rand(1, 8, width, generator=generator) * torch.where(
        beside, 1.0, 30.0
    )
    range_t1 = torch.zeros_like(range_t)
    for moved, shift in ((~beside, turn), (beside, slide)):  # frame t's column c is frame t+1's column c + shift
        range_t1[..., (columns[moved] + shift) % width] = range_t[..., moved]
    shifts = tuple(range(-12, 13))
    assert int(best_shifts(range_t, range_t1, shifts, tolerance=0.02)) == slide
    assert int(best_shifts(range_t, range_t1, shifts, tolerance=0.02, far=20.0)) == turn


def moved_match_by_hand(
    far_points: FarPoints, range_t1: np.ndarray, step: float, shift: float, tolerance: float
) -> np.ndarray:
    """(B,) `moved_matches`' score at one step and shift, point by point: frame t+1's range interpolated between the two
    columns about the point's moved bearing where both hold a point, else the nearer column's; no match where empty."""
    batch, _, width = range_t1.shape
    score = np.zeros(batch)
    for i, (x, y, pair, row) in enumerate(zip(*(value.numpy() for value in far_points[:4]), strict=True)):
        ahead = x - step
        moved, column = np.hypot(ahead, y), (np.pi - np.arctan2(y, ahead)) * width / (2 * np.pi) - 0.5 + shift
        left = int(np.floor(column))
        between, (at_left, at_right) = column - left, range_t1[pair, row, [left % width, (left + 1) % width]]
        if at_left > 0 and at_right > 0:
            target = at_left + between * (at_right - at_left)
        else:
            target = at_left if between < 0.5 else at_right
        if target > 0:
            score[pair] += float(far_points.weights[pair, i]) * np.exp(-abs(target - moved) / (tolerance * moved))
    return score


def test_the_moved_match_reads_frame_t1_between_columns_and_nothing_where_it_is_empty():
    """`moved_matches` and its whole-column form `whole_column_matches` give the score computed point by point, on
    frames with empty pixels, at steps forward and back and at shifts that wrap round the image."""
    frame_t, frame_t1 = frames(batch=2, height=4, width=60, seed=3)
    range_t1 = frame_t1[:, :2].square().sum(dim=1).sqrt()  # 0 at the empty pixels
    range_t1[:, :, 10:14] = 0.0  # and a gap, which a point reads as its nearer column's emptiness
    weight = torch.rand(frame_t.shape[0], *frame_t.shape[2:], generator=torch.Generator().manual_seed(4))
    far_points = FarPoints.of(frame_t, weight * (frame_t[:, :2].norm(dim=1) > 5.0))  # steps of 1.5 m: no point reached
    steps, shifts = torch.tensor([[-1.0, 0.0, 1.5]] * 2), (0, -1, 1, -7, 7)
    whole = whole_column_matches(far_points, range_t1, steps, shifts, 0.05)
    fractional = moved_matches(far_points, range_t1, steps, torch.tensor([[0.0, -1.0, 1.0, -7.0, 7.0]] * 2), 0.05)
    by_hand = np.stack(
        [
            [moved_match_by_hand(far_points, range_t1.numpy(), step, shift, 0.05) for shift in shifts]
            for step in (-1.0, 0.0, 1.5)
        ]
    ).transpose(2, 0, 1)  # (B, S, K)
    assert by_hand.min() > 0.1
    np.testing.assert_allclose(whole.numpy(), by_hand, rtol=1e-4)
    np.testing.assert_allclose(fractional.numpy(), by_hand, rtol=1e-4)
    between = moved_matches(far_points, range_t1, steps, torch.tensor([[0.3, 2.6]] * 2), 0.05)
    expected = [
        [moved_match_by_hand(far_points, range_t1.numpy(), step, shift, 0.05) for shift in (0.3, 2.6)]
        for step in (-1.0, 0.0, 1.5)
    ]
    np.testing.assert_allclose(between.numpy(), np.transpose(expected, (2, 0, 1)), rtol=1e-4)
    nothing = whole_column_matches(far_points, torch.zeros_like(range_t1), steps, shifts, 0.05)
    assert float(nothing.max()) < 1e-30
    in_float64 = best_motion(frame_t.double(), frame_t1.double(), shifts, 0.05, 5.0, (-1.0, 0.0, 1.0))
    torch.testing.assert_close(
        torch.stack(in_float64).float(),
        torch.stack(best_motion(frame_t, frame_t1, shifts, 0.05, 5.0, (-1.0, 0.0, 1.0))),
    )


def test_moved_alignment_reads_the_turn_on_a_curve():
    """On a street curving at a 30 m radius, the sensor 1.5 m further along turns by 2.9 deg (5.7 columns). The far
    scene ahead lies off the axis and comes 1.5 m nearer, beyond the match tolerance, so the plain far match misses
    the turn; with frame t's far points first moved by the best forward step it finds it, to a tenth of a column, and
    the step to a centimetre."""
    radius, step = 30.0, 1.5
    along = np.linspace(-1.2, 1.2, 241)
    scene = build_street(np.column_stack([radius * np.sin(along), radius - radius * np.cos(along)]), seed=0)

    def on_the_curve(s: float) -> np.ndarray:
        pose = np.eye(4)
        pose[:3, :3] = Rotation.from_euler("z", s / radius).as_matrix()
        pose[:3, 3] = radius * np.sin(s / radius), radius - radius * np.cos(s / radius), 1.73
        return pose

    rng = np.random.default_rng(1)
    frame_t, frame_t1 = (
        torch.from_numpy(np.concatenate(scan_maps(simulate_hdl64(scene, on_the_curve(s), rng)[:, :3])))[None]
        for s in (0.0, step)
    )
    shifts, turn = tuple(range(-12, 13)), np.degrees(step / radius) / 0.5
    steps = DeepLO(ModelConfig(width=8, feature=32, hidden=16, align=True, align_far=20.0, align_motion=3.0)).steps
    assert steps[0] == -3.0 and steps[-1] == 3.0 and len(steps) == 25
    moved, forward = best_motion(frame_t, frame_t1, shifts, 0.02, 20.0, steps)
    plain = int(best_shifts(frame_t[:, :3].norm(dim=1), frame_t1[:, :3].norm(dim=1), shifts, 0.02, 20.0))
    assert abs(float(moved) - turn) < 0.1 and plain <= 1, float(moved)  # 5.73 columns
    truth = radius * np.sin(step / radius)  # the step along frame t's x (1.4997 m)
    assert abs(float(forward) - truth) < 0.01, float(forward)
    forward_aligned = DeepLO(
        ModelConfig(
            width=8,
            feature=32,
            hidden=16,
            align=True,
            align_far=20.0,
            align_motion=3.0,
            align_columns=12,
            align_forward=True,
        )
    ).eval()
    torch.nn.init.zeros_(forward_aligned.pose_net.translation.weight)  # the network's own translation: none
    with torch.no_grad():
        t, _ = forward_aligned(frame_t, frame_t1)
    sideways = float(forward) * np.tan(np.radians(float(moved) * 0.5) / 2)  # the chord of the turn: half its angle
    torch.testing.assert_close(
        t[0], torch.tensor([float(forward), sideways, 0.0], dtype=t.dtype)
    )  # the pose's translation is the chord's
    assert abs(sideways - radius * (1 - np.cos(step / radius))) < 0.005  # 0.0375 m
    alone = MotionAlignment(forward_aligned.config)  # the same, no network: the alignment baseline
    with torch.no_grad():
        t_alone, q_alone = alone(frame_t, frame_t1)
    torch.testing.assert_close(t_alone[0], t[0])
    motion = np.linalg.inv(on_the_curve(0.0)) @ on_the_curve(step)
    assert np.linalg.norm(t_alone[0].double().numpy() - motion[:3, 3]) < 0.01  # 0.8 mm
    yaw = Rotation.from_quat(q_alone[0].double().numpy(), scalar_first=True).as_euler("xyz", degrees=True)
    assert abs(yaw[2] - np.degrees(step / radius)) < 0.05 and np.abs(yaw[:2]).max() < 1e-9, yaw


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


def test_folded_batch_norms_give_the_networks_own_outputs():
    torch.manual_seed(0)
    model = DeepLO(ModelConfig(width=8, feature=64, hidden=32, norm="batch", normal_norm="group"))
    for module in model.modules():  # statistics and affine parameters far from a fresh BatchNorm's
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-1, 1), module.running_var.uniform_(0.2, 3)
            module.weight.data.uniform_(0.5, 2), module.bias.data.uniform_(-1, 1)
    model.eval()
    folded = fold_batch_norms(model)
    assert _norm_kinds(folded.vertex_net) == set() and _norm_kinds(folded.normal_net) == {torch.nn.GroupNorm}
    assert _norm_kinds(model.vertex_net) == {torch.nn.BatchNorm2d}  # the model itself is left as it was
    with torch.no_grad():
        (t, q), (t_folded, q_folded) = model(*frames()), folded(*frames())
    assert t.abs().max() > 1e-3  # a motion, not the fresh heads' zeros
    torch.testing.assert_close(t_folded, t, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(q_folded, q, rtol=1e-4, atol=1e-6)
