"""DeepLO losses (`deeplo.training.losses`): supervised and unsupervised terms, the loss balance, landscapes on
generated and real scans."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from deeplo.geometry.rotations import euler_to_matrix, matrix_to_quaternion, pose_matrix
from deeplo.geometry.se3 import make_pose, pose_from_euler
from deeplo.io.formats.kitti import read_scan
from deeplo.maps.normals import NormalParams, compute_normals
from deeplo.maps.projection import ProjectionParams, pixel_coordinates as numpy_pixel_coordinates, project
from deeplo.training.losses import LossBalance, associate, pixel_coordinates, supervised_terms, unsupervised_terms

KITTI = ProjectionParams()
AXES = ("x", "y", "z", "roll", "pitch", "yaw")


def maps_of(points: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    vertex, _ = project(points, KITTI)
    return torch.from_numpy(vertex)[None], torch.from_numpy(compute_normals(vertex, NormalParams()))[None]


def perturbed(pose: np.ndarray, offsets: np.ndarray) -> torch.Tensor:
    """(M, 4, 4) float32 poses ``pose @ D`` for offsets (M, 6): translation (m), Euler angles (deg)."""
    offsets = torch.as_tensor(offsets, dtype=torch.float64)
    delta = torch.eye(4, dtype=torch.float64).repeat(len(offsets), 1, 1)
    delta[:, :3, :3] = euler_to_matrix(torch.deg2rad(offsets[:, 3:]))
    delta[:, :3, 3] = offsets[:, :3]
    return (torch.from_numpy(pose) @ delta).float()


def icp_loss(pair: dict, poses: torch.Tensor, chunk: int = 32, **options) -> np.ndarray:
    """L_icp of each of (M, 4, 4) poses on one frame pair (``options``: `unsupervised_terms`' own)."""
    out = []
    for batch in torch.split(poses, chunk):
        b = len(batch)
        expand = [pair[k].expand(b, -1, -1, -1) for k in ("vertex_t", "normal_t", "vertex_t1")]
        out.append(unsupervised_terms(*expand, batch, KITTI, **options)["icp"])
    return torch.cat(out).numpy()


def axis_sweep(
    pair: dict, pose: np.ndarray, axis: int, span: float, n: int = 21, **options
) -> tuple[np.ndarray, np.ndarray]:
    grid = np.linspace(-span, span, n)
    offsets = np.zeros((n, 6))
    offsets[:, axis] = grid
    return grid, icp_loss(pair, perturbed(pose, offsets), **options)


def unimodal(values: np.ndarray) -> bool:
    k = int(values.argmin())
    return bool((np.diff(values[: k + 1]) <= 0).all() and (np.diff(values[k:]) >= 0).all())


@pytest.fixture(scope="module")
def generated_pair(street_scans) -> dict:
    """Two simulated HDL-64E scans of a street, 0.8 m and 1.5 deg of yaw apart, with the true T_t_t1."""
    points_t, points_t1, truth = street_scans
    vertex_t, normal_t = maps_of(points_t)
    vertex_t1, _ = maps_of(points_t1)
    return {"vertex_t": vertex_t, "normal_t": normal_t, "vertex_t1": vertex_t1, "truth": truth}


@pytest.mark.parametrize("rotation", ["euler", "quaternion"])
def test_supervised_loss_is_zero_at_truth(rotation):
    rotations = Rotation.random(8, random_state=3)
    q = torch.from_numpy(rotations.as_quat(scalar_first=True))
    truth = pose_matrix(torch.randn(8, 3, dtype=torch.float64), q)
    for sign in (1, -1):  # q and -q are the same rotation
        terms = supervised_terms(truth[:, :3, 3], sign * q, truth, rotation)
        assert terms["t"].abs().max() < 1e-12 and terms["r"].abs().max() < 1e-6


def test_supervised_euler_loss_wraps_at_180_degrees():
    truth = torch.from_numpy(pose_from_euler(np.zeros(3), [0.0, 0.0, 179.5], degrees=True))[None]
    guess = torch.from_numpy(Rotation.from_euler("xyz", [0.0, 0.0, -179.5], degrees=True).as_quat(scalar_first=True))[
        None
    ]
    assert supervised_terms(torch.zeros(1, 3, dtype=torch.float64), guess, truth)["r"].item() == pytest.approx(1.0)


def offset_gradient(loss_of_pose, truth: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """d loss / d offset at each offset (rows), offsets as in `perturbed` (translation m, rotation deg)."""
    gradients = []
    for offset in offsets:
        delta = torch.tensor(offset, dtype=torch.float32, requires_grad=True)
        pose = torch.eye(4).clone()
        pose[:3, :3] = euler_to_matrix(torch.deg2rad(delta[3:]))
        pose[:3, 3] = delta[:3]
        loss_of_pose(torch.from_numpy(truth).float() @ pose).backward()
        gradients.append(delta.grad.numpy())
    return np.array(gradients)


def signed_axis_offsets(step_m: float, step_deg: float) -> np.ndarray:
    steps = np.diag([step_m] * 3 + [step_deg] * 3)
    return np.concatenate([steps, -steps])


@pytest.mark.parametrize("rotation", ["euler", "quaternion"])
def test_supervised_gradient_points_to_truth(rotation):
    truth = pose_from_euler([0.8, 0.05, 0.01], [0.3, -0.2, 1.5], degrees=True)
    target = torch.from_numpy(truth).float()[None]

    def loss(pose):
        q = matrix_to_quaternion(pose[None, :3, :3])
        return sum(supervised_terms(pose[None, :3, 3], q, target, rotation).values()).sum()

    offsets = signed_axis_offsets(0.1, 0.5)
    gradient = offset_gradient(loss, truth, offsets)
    axis = np.argmax(np.abs(offsets), axis=1)
    assert (np.sign(gradient[np.arange(12), axis]) == np.sign(offsets[np.arange(12), axis])).all()


def test_torch_projection_matches_numpy_projection():
    points = np.random.default_rng(4).normal(0, 20, (10000, 3))
    u, v = pixel_coordinates(torch.from_numpy(points.T)[None], KITTI)
    u_np, v_np = numpy_pixel_coordinates(points, KITTI)
    np.testing.assert_allclose(u[0].numpy(), u_np, atol=1e-9)
    np.testing.assert_allclose(v[0].numpy(), v_np, atol=1e-9)


def test_identity_pair_has_zero_loss(generated_pair):
    vertex, normal = generated_pair["vertex_t"], generated_pair["normal_t"]
    terms = unsupervised_terms(vertex, normal, vertex, torch.eye(4)[None], KITTI)
    assert terms["icp"].item() < 1e-4  # every point finds itself (its own pixel)
    assert terms["fov"].item() < 1e-6


def test_fov_term_counts_points_leaving_the_image_and_pulls_them_back(generated_pair):
    vertex, normal = generated_pair["vertex_t"], generated_pair["normal_t"]
    lift = torch.tensor(3.0, requires_grad=True)
    pose = torch.eye(4).clone()
    pose[2, 3] = lift  # 3 m up: the ground rows leave the bottom of the image
    fov = unsupervised_terms(vertex, normal, vertex, pose[None], KITTI)["fov"]
    fov.sum().backward()
    assert 0.05 < fov.item() < 1.0
    assert lift.grad.item() > 0  # descending lowers the sensor back


def test_the_papers_heaviside_fov_is_the_share_of_points_outside_with_no_gradient(generated_pair):
    """``fov="step"``: exactly the share of moved points outside the image (the gated form counts fewer, those past
    the gate, and smoothly); the count gives the pose no gradient."""
    from deeplo.training.losses import associate, outside_distance

    vertex, normal = generated_pair["vertex_t"], generated_pair["normal_t"]
    pose = torch.eye(4).clone()
    pose[2, 3] = torch.tensor(3.0, requires_grad=True)  # 3 m up: the ground rows leave the bottom of the image
    pairs = associate(vertex, normal, vertex.flatten(2), pose[None], KITTI)
    outside = (outside_distance(pairs.moved, pairs.u, pairs.v, KITTI) > 0)[pairs.valid].float().mean()
    step = unsupervised_terms(vertex, normal, vertex, pose[None], KITTI, fov="step")["fov"]
    gated = unsupervised_terms(vertex, normal, vertex, pose[None], KITTI, fov="gated")["fov"]
    assert step.item() == pytest.approx(outside.item()) and 0.05 < step.item() < 1.0 and gated.item() < step.item()
    assert gated.requires_grad and not step.requires_grad
    with pytest.raises(ValueError, match="field-of-view loss must be 'gated' or 'step'"):
        unsupervised_terms(vertex, normal, vertex, pose[None], KITTI, fov="soft")


def test_unsupervised_terms_are_per_pair_in_a_batch(generated_pair):
    p = generated_pair
    poses = perturbed(p["truth"], np.array([[0.0] * 6, [0.3, 0, 0, 0, 0, 2.0]]))
    batched = icp_loss(p, poses)
    single = [icp_loss(p, pose[None])[0] for pose in poses]
    np.testing.assert_allclose(batched, single, rtol=1e-6)
    assert batched[0] < batched[1]


def test_unsupervised_loss_is_smallest_at_the_true_pose(generated_pair):
    for axis in range(6):
        span, tolerance = (0.1, 0.05) if axis < 3 else (0.3, 0.1)
        grid, loss = axis_sweep(generated_pair, generated_pair["truth"], axis, span)
        assert abs(grid[loss.argmin()]) <= tolerance, f"{AXES[axis]}: minimum at {grid[loss.argmin()]:+.3f}"


def test_the_geman_mcclure_minimum_lies_millimetres_from_the_truth(generated_pair):
    """L1's minimum lies up to 7 mm off along a translation axis: residuals of decimetres (a pixel's point and the
    one landing in it on either side of an edge) pull it; the kernel weighs them as little as the gate does."""
    off = {}
    for kernel in ("l1", "geman-mcclure"):
        minima = []
        for axis in range(3):
            grid, loss = axis_sweep(generated_pair, generated_pair["truth"], axis, 0.008, n=33, kernel=kernel)
            minima.append(abs(grid[loss.argmin()]))
        off[kernel] = max(minima)
    assert off["geman-mcclure"] <= 0.0025 < off["l1"], off


def wall_maps(distance: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Vertex and normal maps of a wall ``distance`` m ahead, each pixel holding the point on its centre's ray."""
    rows, columns = np.meshgrid(np.arange(KITTI.height) + 0.5, np.arange(KITTI.width) + 0.5, indexing="ij")
    azimuth = np.deg2rad(KITTI.fov_h / 2 - columns * KITTI.res_h)
    elevation = np.deg2rad(KITTI.fov_up - rows * KITTI.res_v)
    ray = np.stack([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    ahead = ray[0] > 0.5
    vertex = np.where(ahead, ray * distance / np.where(ahead, ray[0], 1.0), 0.0)
    normal = np.where(ahead, np.array([-1.0, 0.0, 0.0])[:, None, None], 0.0)
    return torch.from_numpy(vertex).float()[None], torch.from_numpy(normal).float()[None]


def test_bilinear_association_pairs_a_point_with_the_surface_where_it_lands():
    """On a wall the blend of four pixels lies where the point lands, the pixel's own point up to half a pixel away;
    a point whose four pixels are not all held keeps the pixel it falls in."""
    vertex, normal = wall_maps(10.0)
    rng = np.random.default_rng(3)
    landing = np.column_stack([np.full(2000, 10.0), rng.uniform(-5, 5, 2000), rng.uniform(-3, 0, 2000)])
    points = torch.from_numpy(landing.T).float()[None]
    offsets = {}
    for bilinear in (False, True):
        pairs = associate(vertex, normal, points, torch.eye(4)[None], KITTI, bilinear)
        assert pairs.associated.all()
        offsets[bilinear] = pairs.offset.norm(dim=1).median().item()
    assert offsets[True] < 0.002 < 0.02 < offsets[False], offsets
    holed = vertex.clone()
    holed[..., ::2, ::2] = 0.0  # every point now has a hole among its four nearest pixels
    nearest = associate(holed, normal, points, torch.eye(4)[None], KITTI)
    blended = associate(holed, normal, points, torch.eye(4)[None], KITTI, bilinear=True)
    torch.testing.assert_close(blended.offset, nearest.offset)


def test_unsupervised_loss_is_a_single_basin_around_the_true_pose(generated_pair):
    truth = generated_pair["truth"]
    for axis in range(6):
        _, loss = axis_sweep(generated_pair, truth, axis, 0.5 if axis < 3 else 3.0)
        assert unimodal(loss), f"{AXES[axis]}: {np.round(loss, 4)}"
        assert min(loss[0], loss[-1]) > 2 * loss.min()
    rng = np.random.default_rng(5)
    offsets = np.concatenate([rng.uniform(-0.3, 0.3, (48, 3)), rng.uniform(-2.0, 2.0, (48, 3))], axis=1)
    at_truth = icp_loss(generated_pair, perturbed(truth, np.zeros((1, 6))))[0]
    assert (icp_loss(generated_pair, perturbed(truth, offsets)) > at_truth).all()


def test_unsupervised_gradient_points_to_truth(generated_pair):
    p = generated_pair

    def loss(pose):
        return unsupervised_terms(p["vertex_t"], p["normal_t"], p["vertex_t1"], pose[None], KITTI)["icp"].sum()

    offsets = signed_axis_offsets(0.1, 0.5)
    gradient = offset_gradient(loss, p["truth"], offsets)
    axis = np.argmax(np.abs(offsets), axis=1)
    assert (np.sign(gradient[np.arange(12), axis]) == np.sign(offsets[np.arange(12), axis])).all()


def test_loss_balance_starts_at_minus_three_and_weighs_terms():
    balance = LossBalance()
    assert all(s.item() == -3.0 for s in balance.s.values())
    terms = {"icp": torch.tensor(0.1), "fov": torch.tensor(0.02)}
    total = balance(terms)
    assert total.item() == pytest.approx((0.1 + 0.02) * np.exp(3.0) - 6.0, rel=1e-6)
    total.backward()
    assert balance.s["icp"].grad.item() == pytest.approx(1 - 0.1 * np.exp(3.0), rel=1e-6)
    assert balance.s["t"].grad is None  # absent terms are left alone


def point_to_plane_icp(source: np.ndarray, target: np.ndarray, normals: np.ndarray, iterations: int = 30) -> np.ndarray:
    """A plain point-to-plane ICP (nearest neighbours within 1 m), started from the identity."""
    tree, pose = cKDTree(target), np.eye(4)
    for _ in range(iterations):
        moved = source @ pose[:3, :3].T + pose[:3, 3]
        distance, j = tree.query(moved, distance_upper_bound=1.0)
        ok = np.isfinite(distance)
        p, q, n = moved[ok], target[j[ok]], normals[j[ok]]
        x = np.linalg.lstsq(np.hstack([np.cross(p, n), n]), -((p - q) * n).sum(1), rcond=None)[0]
        pose = make_pose(Rotation.from_rotvec(x[:3]), x[3:]) @ pose
    return pose


def valid_points(vertex: torch.Tensor, normal: torch.Tensor | None = None):
    v = vertex[0].reshape(3, -1).T.numpy()
    r = np.linalg.norm(v, axis=1)
    keep = (r > 3) & (r < 70)
    if normal is None:
        return v[keep]
    n = normal[0].reshape(3, -1).T.numpy()
    keep &= np.abs(n).sum(1) > 0
    return v[keep], n[keep]


@pytest.fixture(scope="module")
def real_pair(real_kitti_root) -> dict:
    folder = real_kitti_root / "sequences" / "00" / "velodyne"
    vertex_t, normal_t = maps_of(read_scan(folder / "000000.bin").points)
    vertex_t1, _ = maps_of(read_scan(folder / "000001.bin").points)
    target, normals = valid_points(vertex_t, normal_t)
    icp = point_to_plane_icp(valid_points(vertex_t1)[::4], target, normals)
    return {"vertex_t": vertex_t, "normal_t": normal_t, "vertex_t1": vertex_t1, "icp": icp}


def test_real_scans_loss_has_a_single_basin_at_the_icp_pose(real_pair):
    icp = real_pair["icp"]
    assert 0.6 < icp[0, 3] < 0.8  # the scans' own motion (the GT's 0.86 m is off on these frames)
    for axis in range(6):
        _, loss = axis_sweep(real_pair, icp, axis, 2.0 if axis < 3 else 10.0)
        assert unimodal(loss), f"{AXES[axis]}: {np.round(loss, 3)}"
    grid = np.linspace(-1, 1, 11)
    for a, b, span_a, span_b in ((0, 1, 2.0, 2.0), (0, 5, 2.0, 10.0)):  # x-y and x-yaw planes
        offsets = np.zeros((121, 6))
        offsets[:, a], offsets[:, b] = (g.ravel() for g in np.meshgrid(grid * span_a, grid * span_b, indexing="ij"))
        loss = icp_loss(real_pair, perturbed(icp, offsets)).reshape(11, 11)
        padded = np.pad(loss, 1, constant_values=np.inf)
        neighbours = np.min(
            [np.roll(np.roll(padded, i, 0), j, 1) for i in (-1, 0, 1) for j in (-1, 0, 1) if i or j], axis=0
        )
        assert (loss < neighbours[1:-1, 1:-1]).sum() == 1, f"{AXES[a]}-{AXES[b]}: more than one local minimum"


def test_real_scans_loss_minimum_agrees_with_icp(real_pair):
    for axis in range(6):
        span, tolerance = (0.2, 0.05) if axis < 3 else (1.0, 0.2)
        grid, loss = axis_sweep(real_pair, real_pair["icp"], axis, span)
        assert abs(grid[loss.argmin()]) <= tolerance, f"{AXES[axis]}: minimum {grid[loss.argmin()]:+.3f} from ICP"


def test_real_scans_mean_over_kept_pairs_only_has_spurious_minima(real_pair):
    """Why L_icp counts rejected pairs at the gate: the mean over kept pairs alone rewards rejecting them."""
    _, loss = axis_sweep(real_pair, real_pair["icp"], 0, 2.0, truncate=False)
    assert not unimodal(loss)
