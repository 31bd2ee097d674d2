"""The alignment (`deeplo.network.alignment`): column matches, the far and moved alignments, and an aligning
network turning with the second frame exactly."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from deeplo.config.model import ModelConfig
from deeplo.evaluate.kitti_metric import rotation_error
from deeplo.geometry.rotations import pose_matrix, yaw_matrix
from deeplo.io.formats.kitti import read_scan
from deeplo.maps.scan import scan_maps
from deeplo.maps.transform import roll_columns, rotate_frames
from deeplo.network.alignment import (
    FarPoints,
    MotionAlignment,
    best_motion,
    best_shifts,
    column_matches,
    moved_matches,
    whole_column_matches,
)
from deeplo.network.model import DeepLO
from deeplo.synth.kitti import simulate_hdl64
from deeplo.synth.scene import build_street
from tests.helpers.maps import KITTI, frame_of
from tests.helpers.network import frames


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


def test_the_moved_match_reads_frame_t1_between_columns_and_nothing_where_empty():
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


@pytest.mark.parametrize(
    "far, motion, forward",
    [(0.0, 0.0, False), (20.0, 0.0, False), (20.0, 3.0, False), (20.0, 3.0, True)],
    ids=["every pixel", "far ahead and behind", "far, moved by the best step", "and frame t moved by it"],
)
def test_an_aligning_network_turns_with_the_second_frame_exactly(real_kitti_root, far, motion, forward):
    """With ``align`` the network sees the pair with the best turn taken out: turning frame t+1 by k more columns
    turns the predicted pose by exactly that, whatever the weights; a scan and itself turned come out at the turn
    before any training. With ``align_motion`` the match moves the sensor along the chord of the turn, half its angle
    sideways, which frame t+1 turned alone is not: its rotation still turns with it to 2e-4 (0.01 deg)."""
    scans = [
        read_scan(real_kitti_root / "sequences" / "00" / "velodyne" / f"{i:06d}.bin").points[:, :3] for i in (0, 2)
    ]
    frame_t, frame_t1 = (
        frame_of(points.astype(np.float64)).double() for points in scans
    )  # the turn: a fraction of a column
    small = dict(width=8, feature=32, hidden=16)
    torch.manual_seed(0)
    aligning = (
        DeepLO(ModelConfig(**small, align=True, align_far=far, align_motion=motion, align_forward=forward))
        .double()
        .eval()
    )
    plain = DeepLO(ModelConfig(**small)).double().eval()
    shift = torch.tensor([-7])
    turn = yaw_matrix(-shift.double() * np.radians(KITTI.res_h))  # 3.5 deg

    def turned(frame: torch.Tensor) -> torch.Tensor:
        return rotate_frames(roll_columns(frame, shift), turn[:, :3, :3])

    with torch.no_grad():
        pose, pose_turned = (pose_matrix(*aligning(frame_t, f)) for f in (frame_t1, turned(frame_t1)))
        itself = [pose_matrix(*network(frame_t, turned(frame_t)))[0].numpy() for network in (aligning, plain)]
    if motion:  # an arc: the sensor moves along the chord of the turn, which frame t+1 turned alone is not
        torch.testing.assert_close(pose_turned[:, :3, :3], (pose @ turn.transpose(1, 2))[:, :3, :3], atol=2e-4, rtol=0)
    else:
        torch.testing.assert_close(pose_turned, pose @ turn.transpose(1, 2), atol=1e-9, rtol=0)
    expected = turn[0].transpose(0, 1).numpy()
    assert np.degrees(rotation_error(itself[0] @ np.linalg.inv(expected))) < 0.1
    assert np.degrees(rotation_error(itself[1] @ np.linalg.inv(expected))) > 3.4
