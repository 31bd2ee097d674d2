"""The alignment (``align``): what deeplo reads of a pair's motion from the maps alone, before the network.

``align``: frame t+1 is turned about the vertical by the whole-column shift at
which the two range images match best over the whole image (`best_shifts`), so that the network sees
the pair with most of the turn taken out and predicts the rest; the pose is the network's composed
with that turn. ``align_far``: only frame t's far pixels choose the shift, weighted towards ahead and
behind, where the sensor's own forward motion moves a point's bearing least (`best_shifts`). ``align_motion``: those
far points are first moved by each forward step up to +-that many metres, so that a long step between the frames
(submaps 1-2 m apart) does not hide the turn (`best_motion`); ``align_columns`` widens the turns tried
beyond the matches' +-``match_columns``. ``align_forward``: the network also sees frame t from the best step ahead,
along the chord of the turn, and predicts the rest of the translation; the pose's translation is the chord's plus the
network's. With ``align_motion`` the turn is a fraction of a column (`best_motion`): frame t+1's pixels move by whole
columns, its points turn by the angle itself. ``align_level``: frame t+1 is also tilted so that its ground lies on
frame t's (`deeplo.geometry.ground`): the roll and pitch of the motion, a tenth of a pixel, which the network does not
read; the network's rotation is then its turn about the vertical alone (`deeplo.network.model`).

`MotionAlignment` is that reading alone, no network: the ``alignment`` baseline.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import torch
from torch import Tensor, nn

from deeplo.config.model import ModelConfig
from deeplo.geometry.ground import ground_planes, levelling
from deeplo.geometry.rotations import matrix_to_quaternion, yaw_matrix

MOTION_STEP = 0.25  # metres between two forward steps of `best_motion`'s first search
REFINEMENTS = (1.0, 0.2)  # `best_motion`'s refining grids: +-MOTION_STEP and +-1 column, then +-1/5 of those
LEVEL_NORMAL = (
    0.7  # |z| of the normal beyond which a far point lies on a level surface (the road): no vote in `best_motion`
)
MATCH_FLOOR = (
    -80.0
)  # the moved match's exponent is clamped here: below about -87 CPU exp is ~10x slower, the match nil anyway
NO_RANGE = -1e6  # what the moved match reads where frame t+1 holds no point: a range no point matches


class MotionAlignment(nn.Module):
    """``(frame_t, frame_t1) -> (t, q)``: the motion ``align_motion``'s alignment reads alone, no network (`alignment`):
    the turn of `best_motion`, the translation along its chord (`chord`) and, with ``align_level``, the tilt between the
    two grounds. A model-based baseline that shows what the network adds."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        if not (config.align and config.align_motion and config.align_far):
            raise ValueError("the motion alignment needs align, align_far and align_motion")
        self.config = config

    def forward(self, frame_t: Tensor, frame_t1: Tensor) -> tuple[Tensor, Tensor]:
        _, rotation, translation = alignment(frame_t, frame_t1, self.config)
        return translation, matrix_to_quaternion(rotation)


def alignment(frame_t: Tensor, frame_t1: Tensor, config: ModelConfig) -> tuple[Tensor, Tensor, Tensor]:
    """What ``align`` reads of ``T_t_t1`` before the network: (B,) the turn in whole columns (frame t+1's pixels roll
    by it), (B, 3, 3) the rotation and (B, 3) the translation (zero without ``align_motion``).

    The turn of `best_shifts`, or with ``align_motion`` the turn and step of `best_motion` (the translation along the
    turn's chord, `chord`). ``align_level``: the rotation also tilts frame t+1 onto frame t's ground
    (`deeplo.geometry.ground`)."""
    c = config
    with torch.no_grad():
        if c.align_motion:
            turn, step = best_motion(frame_t, frame_t1, turns_tried(c), c.match_tolerance, c.align_far, steps_tried(c))
        else:
            turn = best_shifts(
                range_image(frame_t), range_image(frame_t1), turns_tried(c), c.match_tolerance, c.align_far
            ).to(frame_t.dtype)
            step = torch.zeros_like(turn)
        angle = turn * (2 * math.pi / frame_t.shape[-1])  # t+1's column c + k is t's column c
        rotation, translation = yaw_matrix(angle)[:, :3, :3], chord(step, angle)
        if c.align_level:
            (normal_t, found_t), (normal_t1, found_t1) = ground_planes(frame_t), ground_planes(frame_t1)
            rotation = levelling(normal_t, normal_t1, rotation, found_t & found_t1) @ rotation
    return turn.round().long(), rotation, translation


def match_shifts(config: ModelConfig) -> tuple[int, ...]:
    """The column shifts of `column_matches`: +-``match_columns`` every ``match_step`` (none without
    ``match_columns``)."""
    reach = config.match_columns
    return tuple(range(-reach, reach + 1, config.match_step)) if reach else ()


def turns_tried(config: ModelConfig) -> tuple[int, ...]:
    """The column shifts ``align`` tries: every one up to +-``align_columns``, else those of `column_matches`."""
    reach = config.align_columns
    return tuple(range(-reach, reach + 1)) if reach else match_shifts(config)


def steps_tried(config: ModelConfig) -> tuple[float, ...]:
    """The forward steps (m) `best_motion` tries first: +-``align_motion`` every `MOTION_STEP` metres."""
    count = round(config.align_motion / MOTION_STEP)
    return tuple(MOTION_STEP * k for k in range(-count, count + 1))


def column_matches(range_t: Tensor, range_t1: Tensor, shifts: tuple[int, ...], tolerance: float) -> Tensor:
    """(B, S, H, W): for each shift s, how well pixel (r, c) of frame t matches pixel (r, c + s) of frame t+1 in range.

    ``exp(-|rho_t1 - rho_t| / (tolerance rho_t))`` where both hold a point, else 0; columns wrap. A turn
    of the sensor by ``a`` degrees about the vertical moves the scene by ``a / res_h`` columns, so the
    best-matching shift tells the turn, which a convolution alone would have to learn to find.
    """
    reach, width = max(abs(shift) for shift in shifts), range_t.shape[-1]
    wrapped = _wrapped(range_t1, reach)
    empty_t, empty_t1 = range_t <= 0, wrapped <= 0
    scale = -1.0 / (tolerance * range_t).clamp_min(1e-6)
    matches = range_t.new_empty((range_t.shape[0], len(shifts), *range_t.shape[1:]))
    for i, shift in enumerate(shifts):
        columns = slice(reach + shift, reach + shift + width)  # wrapped[..., columns][c] = range_t1[c + shift], a view
        torch.mul((wrapped[..., columns] - range_t).abs_(), scale, out=matches[:, i]).exp_()
        matches[:, i].masked_fill_(empty_t | empty_t1[..., columns], 0.0)
    return matches


def best_shifts(
    range_t: Tensor, range_t1: Tensor, shifts: tuple[int, ...], tolerance: float, far: float = 0.0
) -> Tensor:
    """(B,) the shift of ``shifts`` at which `column_matches` sums highest over the image (ties: the smallest |shift|).

    ``far`` > 0: only frame t's pixels beyond ``far`` metres count, weighted by cos^2 of their azimuth (a 360 deg
    image, column 0 at 180 deg). A forward move of d turns the bearing of a point at range r and azimuth a by about
    d sin(a) / r, which a near wall beside a curving street shows as much as the turn itself; far points ahead
    and behind show the turn alone. Frame t's pixels alone choose: turning frame t+1 shifts the score exactly.
    """
    by_size = sorted(shifts, key=abs)
    with torch.no_grad():
        matches = column_matches(range_t, range_t1, tuple(by_size), tolerance)
        if far > 0:
            matches = matches * far_weights(range_t, far)[:, None]
        score = matches.sum(dim=(2, 3))
    return torch.tensor(by_size, device=range_t.device)[score.argmax(dim=1)]


def best_motion(
    frame_t: Tensor, frame_t1: Tensor, shifts: tuple[int, ...], tolerance: float, far: float, steps: tuple[float, ...]
) -> tuple[Tensor, Tensor]:
    """(B,) the turn (columns, fractional) and (B,) the forward step (m) at which frame t's far points, moved, match
    frame t+1 best.

    As `best_shifts` with ``far`` (the same pixels and weights), but each far point p of frame t (``frame_t``, (B, 6, H,
    W): vertices, normals) is first seen from x = d for every step d of ``steps``: its range |p - d x| is compared with
    frame t+1's range at its new bearing plus the shift (`whole_column_matches`). The best (step, whole-column shift)
    over the image wins. The move matters: a step of 1.5 m changes the range of a point 20 m ahead by 7 %, beyond the
    tolerance that tells ranges apart.

    The match reads frame t+1 in a point's own row, though a step moves the point's elevation too. So it compares
    horizontal ranges, which a wall, a pole or a facade keeps at every elevation, and far points on level surfaces
    (the |z| of their normal above `LEVEL_NORMAL`: the road) do not vote: the road's range in a row is the same from
    anywhere along it, so it would match best at the step 0.

    Then the step and the turn are refined together on the grids of `REFINEMENTS` (11 steps x 11 turns about the last
    best, the first +-`MOTION_STEP` and +-1 column) and moved between grid points by a parabola along each. These
    matches move the sensor along the chord of the turn (`chord`) and read frame t+1 (``frame_t1``) between its points'
    own bearings, not its pixels' centres: the point nearest the sensor wins a pixel wherever in the pixel it lies, so a
    pixel centre's bearing is off by up to half a column, and a step or turn read from it biased. Refining the step and
    the turn one at a time converges slowly on a curve, where the two trade off.
    """
    by_size = sorted(shifts, key=abs)  # ties: the smallest |shift|
    batch, width = frame_t.shape[0], frame_t.shape[-1]
    with torch.no_grad():
        weight = far_weights(range_image(frame_t), far) * (frame_t[:, 5].abs() <= LEVEL_NORMAL)
        far_points = FarPoints.of(frame_t, weight)
        range_t1 = (
            frame_t1[:, :2].square().sum(dim=1).sqrt()
        )  # horizontal ranges (0: empty; no point lies on the z axis)
        coarse = torch.tensor(steps, dtype=frame_t.dtype, device=frame_t.device).expand(batch, -1)
        score = whole_column_matches(far_points, range_t1, coarse, tuple(by_size), tolerance)  # (B, S, K)
        best = score.amax(dim=1).argmax(dim=1)
        turn = torch.tensor(by_size, dtype=frame_t.dtype, device=frame_t.device)[best]
        step = coarse[0, score[torch.arange(batch), :, best].argmax(dim=1)]
        bearings = _columns(frame_t1)
        fifths = torch.arange(-5, 6, dtype=step.dtype, device=step.device) / 5
        for scale in REFINEMENTS:  # each a grid of 11 x 11 (step, turn) about the last best, 1/5 of its spacing apart
            side = (turn * (math.pi / width)).tan()  # the chord's sideways metres a metre forward
            step, turn = _peak(
                step[:, None] + MOTION_STEP * scale * fifths,
                turn[:, None] + scale * fifths,
                lambda steps, turns, side=side: moved_matches(
                    far_points, range_t1, steps, turns, tolerance, side, bearings
                ),
            )
    return turn, step


def _peak(steps: Tensor, turns: Tensor, score: Callable[[Tensor, Tensor], Tensor]) -> tuple[Tensor, Tensor]:
    """(B,) step and (B,) turn: the best of each pair's grid of evenly spaced ``steps`` (B, S) x ``turns`` (B, K) by
    ``score`` (B, S, K), moved along each axis to the peak of the parabola through it and its two neighbours."""
    scores = score(steps, turns)
    batch, count = scores.shape[0], scores.shape[2]
    flat = scores.flatten(1).argmax(dim=1)
    best_step, best_turn = (flat // count).clamp(1, steps.shape[1] - 2), (flat % count).clamp(1, count - 2)
    pairs, around = torch.arange(batch, device=scores.device)[:, None], torch.arange(-1, 2, device=scores.device)
    step = _vertex(steps, best_step, scores[pairs, best_step[:, None] + around, best_turn[:, None]])
    turn = _vertex(turns, best_turn, scores[pairs, best_step[:, None], best_turn[:, None] + around])
    return step, turn


def _vertex(values: Tensor, best: Tensor, three: Tensor) -> Tensor:
    """(B,) ``values`` (B, F, evenly spaced) at ``best`` (B,), moved to the peak of the parabola through ``three`` (B,
    3): the scores at ``best`` - 1, ``best`` and ``best`` + 1 (at most half a spacing)."""
    below, at, above = three.unbind(dim=1)
    curvature = below - 2 * at + above
    offset = torch.where(curvature < 0, 0.5 * (below - above) / curvature.clamp(max=-1e-12), 0.0).clamp(-0.5, 0.5)
    return values.gather(1, best[:, None])[:, 0] + offset * (values[:, 1] - values[:, 0])


class FarPoints(NamedTuple):
    """Frame t's far points in the moved match (`best_motion`): (N,) each one's x, y (m), pair and row, and (B, N) its
    weight in its own pair's row (0 in the others), by which the matches sum to each pair's score."""

    x: Tensor
    y: Tensor
    pair: Tensor
    row: Tensor
    weights: Tensor

    @classmethod
    def of(cls, frame: Tensor, weight: Tensor) -> FarPoints:
        """The points of ``frame`` (B, 6, H, W) where ``weight`` (B, H, W) is not 0."""
        pair, row, column = weight.nonzero(as_tuple=True)
        weights = weight.new_zeros((weight.shape[0], pair.shape[0]))
        weights[pair, torch.arange(pair.shape[0], device=pair.device)] = weight[pair, row, column]
        return cls(frame[pair, 0, row, column], frame[pair, 1, row, column], pair, row, weights)


def moved_matches(
    far_points: FarPoints,
    range_t1: Tensor,
    steps: Tensor,
    shifts: Tensor,
    tolerance: float,
    side: Tensor | None = None,
    bearings_t1: Tensor | None = None,
) -> Tensor:
    """(B, S, K) how well frame t's far points, seen from each forward step (B, S) of their pair, match frame t+1 at
    shifts (B, K).

    ``range_t1`` (B, H, W) and the ranges compared are horizontal. ``shifts`` are in columns and may be fractional.
    ``side`` (B,): the sensor also moves that many metres sideways (+y) a metre of step. Frame t+1's range at a point's
    new bearing plus the shift is interpolated between the two nearest columns where both hold a point (else the nearer
    column's), at their pixels' centres or, given ``bearings_t1`` (B, H, W; `_columns`), at their points' own bearings
    (`_readings`). Reading the nearest column alone favours the step 0, at which a wall along the road or the ground
    matches itself pixel for pixel. The match is ``exp(-|rho_t1 - rho| / (tolerance rho))``, weighted, summed over each
    pair's points.
    """
    batch, height, width = range_t1.shape
    pad = int(shifts.abs().max().ceil()) + 1
    readings = _readings(range_t1, pad, bearings_t1)
    starts, half = _row_starts(far_points, height, width, pad)[:, None], readings.shape[1] // 2
    point_shifts = shifts[far_points.pair]  # (N, K)
    score = range_t1.new_zeros((batch, steps.shape[1], shifts.shape[1]))
    for i in range(steps.shape[1]):
        moved, column = _seen_from(far_points, steps[far_points.pair, i], width, side)
        column = column[:, None] + point_shifts
        left = column.floor()
        between = column - left
        index = starts + left.long() + (between >= 0.5) * half
        nearer, slope, *bearing = (channel.take(index) for channel in readings)  # each (N, K)
        if bearings_t1 is not None:
            between = ((column - bearing[0]) * bearing[1]).clamp_(0.0, 1.0)
        target = torch.addcmul(nearer, between, slope)
        score[:, i] = far_points.weights @ _match(target, moved, tolerance)
    return score


def whole_column_matches(
    far_points: FarPoints, range_t1: Tensor, steps: Tensor, shifts: tuple[int, ...], tolerance: float
) -> Tensor:
    """(B, S, K) `moved_matches` at whole-column ``shifts`` (K, the same for every pair), at pixels' centres. A point
    lies as far between two columns at each of them, so it reads one window of frame t+1 a step, not K values (3x
    faster)."""
    batch, height, width = range_t1.shape
    lowest, count = min(shifts), max(shifts) - min(shifts) + 1
    pad = max(abs(shift) for shift in shifts) + 1
    readings = _readings(range_t1, pad)
    windows = [channel.unfold(0, count, 1) for channel in readings]  # window i: the places i .. i + count - 1
    starts, half = _row_starts(far_points, height, width, pad) + lowest, readings.shape[1] // 2
    score = range_t1.new_zeros((batch, steps.shape[1], count))
    for i in range(steps.shape[1]):
        moved, column = _seen_from(far_points, steps[far_points.pair, i], width)
        left = column.floor()
        between = column - left
        first = starts + left.long() + (between >= 0.5) * half
        nearer, slope = (window.index_select(0, first) for window in windows)  # each (N, count)
        target = torch.addcmul(nearer, between[:, None], slope)
        score[:, i] = far_points.weights @ _match(target, moved, tolerance)
    return score[..., [shift - lowest for shift in shifts]]


def _readings(range_t1: Tensor, pad: int, bearings_t1: Tensor | None = None) -> Tensor:
    """(channels, 2 L) what the moved match reads of frame t+1 between each column and the next (L places: B H (W + 2
    pad - 1), its rows wrapped by ``pad`` columns), for a point nearer the left column (the first L) or the right one:
    where both hold a point, the left range and the slope to the right one; else the nearer column's range
    (`NO_RANGE` if empty) and the slope 0. Given ``bearings_t1``, also the left point's bearing and 1 / the two points'
    spacing, in columns."""
    ranges = _wrapped(range_t1, pad)
    left, right = ranges[..., :-1], ranges[..., 1:]
    both = (left > 0) & (right > 0)
    slope = torch.where(both, right - left, 0.0)
    nearer_left = torch.where(left > 0, left, NO_RANGE)
    nearer_right = torch.where(both, left, torch.where(right > 0, right, NO_RANGE))
    extra = []
    if bearings_t1 is not None:
        bearings = _wrapped(bearings_t1, pad, range_t1.shape[-1])
        extra = [bearings[..., :-1], 1.0 / (bearings[..., 1:] - bearings[..., :-1]).clamp_min(1e-3)]
    return torch.stack(
        [
            torch.cat([nearer_left.flatten(), nearer_right.flatten()]),
            slope.flatten().repeat(2),
            *(channel.flatten().repeat(2) for channel in extra),
        ]
    )


def _row_starts(far_points: FarPoints, height: int, width: int, pad: int) -> Tensor:
    """(N,) where in `_readings` each far point's row starts, plus ``pad``: the place of its column 0."""
    return (far_points.pair * height + far_points.row) * (width + 2 * pad - 1) + pad


def _seen_from(far_points: FarPoints, steps: Tensor, width: int, side: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """(N, 1) the horizontal range and (N,) the column (`bearing_column`) of each far point seen from its step (N,)
    forward and, given ``side`` (B,), that step times its pair's side sideways."""
    ahead = far_points.x - steps
    beside = far_points.y if side is None else far_points.y - steps * side[far_points.pair]
    return (ahead.square() + beside.square()).sqrt()[:, None], bearing_column(beside, ahead, width)


def _match(target: Tensor, moved: Tensor, tolerance: float) -> Tensor:
    """``exp(-|target - moved| / (tolerance moved))``, the exponent clamped at `MATCH_FLOOR`."""
    return (target - moved).abs_().mul_(-1.0 / tolerance / moved).clamp_(min=MATCH_FLOOR).exp_()


def chord(step: Tensor, angle: Tensor) -> Tensor:
    """(B, 3) the translation ``step`` (B,) metres forward along the chord of an arc turning by ``angle`` (B, rad): its
    direction is half the turn, so it goes ``step tan(angle / 2)`` sideways."""
    return torch.stack([step, step * (angle / 2).tan(), torch.zeros_like(step)], dim=1)


def moved_by(frame: Tensor, translation: Tensor) -> Tensor:
    """(B, 6, H, W) ``frame``'s points seen from ``translation`` (B, 3); empty pixels stay empty."""
    return frame - torch.cat([translation, torch.zeros_like(translation)], dim=1)[..., None, None] * validity(frame)


def far_weights(range_t: Tensor, far: float) -> Tensor:
    """(B, H, W) the weight of each of frame t's pixels in the far match: cos^2 of its azimuth beyond ``far`` metres,
    else 0."""
    width = range_t.shape[-1]
    azimuth = math.pi - (torch.arange(width, device=range_t.device, dtype=range_t.dtype) + 0.5) * (2 * math.pi / width)
    return (range_t > far) * azimuth.cos().square()


def _wrapped(image: Tensor, pad: int, period: float = 0.0) -> Tensor:
    """(B, H, W + 2 pad) ``image`` with ``pad`` columns of its other end on either side (minus / plus ``period``)."""
    width = image.shape[-1]
    return torch.cat([image[..., width - pad :] - period, image, image[..., :pad] + period], dim=-1)


def _columns(points: Tensor) -> Tensor:
    """(B, H, W) the column (`bearing_column`) of each pixel's own point's bearing."""
    return bearing_column(points[:, 1], points[:, 0], points.shape[-1])


def bearing_column(y: Tensor, x: Tensor, width: int) -> Tensor:
    """The image column of bearing ``atan2(y, x)`` in pixel centres: -0.5 .. width - 0.5, column 0 at azimuth 180
    deg."""
    return (math.pi - torch.atan2(y, x)) * (width / (2 * math.pi)) - 0.5


def range_image(frame: Tensor) -> Tensor:
    """(B, H, W) range of each pixel (``norm(dim=1)`` of a channel slice is ~10x slower on CPU)."""
    return frame[:, :3].square().sum(dim=1).sqrt()


def validity(frame: Tensor) -> Tensor:
    """(B, 1, H, W) 1 where a pixel of ``frame`` (B, 6, H, W) holds a point, else 0."""
    return (frame[:, :3].abs().sum(dim=1, keepdim=True) > 0).to(frame.dtype)
