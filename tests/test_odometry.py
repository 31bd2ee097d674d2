"""deeplo.scan_maps, test-time refinement, deeplo.Odometry and `pipe odometry`."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner, Result
from scipy.spatial.transform import Rotation

import deeplo
from deeplo import Odometry
from deeplo.evaluate.trajectory_io import read_kitti_poses, read_tum_poses
from deeplo.geometry.se3 import invert, pose_from_euler
from deeplo.io.formats import kitti
from deeplo.io.store import PARAMETER_KEYS, open_group
from deeplo.maps.normals import NormalParams, compute_normals
from deeplo.maps.projection import ProjectionParams, project
from deeplo.network.model import DeepLO, ModelConfig
from deeplo.odometry.infer import predict_pair
from deeplo.odometry.local_map import LocalMap
from deeplo.odometry.odometry import DEFAULT_LOCAL_MAP, DEFAULT_REFINE
from deeplo.odometry.refine import RefineParams, refine
from deeplo.synth.kitti import write_kitti_sequence
from deeplo.training.losses import unsupervised_terms
from pipelines.cli import main


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Refinement on one thread, as `pipe odometry` runs it."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_import_deeplo_is_cheap_and_maps_needs_no_store():
    code = "import sys, deeplo; print(sorted({'torch', 'numba', 'zarr'} & set(sys.modules)))"
    assert (
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "[]"
    )
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-30, 30, (5000, 2)), rng.uniform(-2, 1, 5000)]).astype(np.float32)
    projection = ProjectionParams(fov_h=180.0, res_h=1.0)
    vertex, normal = deeplo.scan_maps(points, projection, NormalParams(window_cols=5))
    expected, _ = project(points, projection)
    np.testing.assert_array_equal(vertex, expected)
    np.testing.assert_array_equal(normal, compute_normals(expected, NormalParams(window_cols=5), wraps=False))
    with_reflectance = np.column_stack([points, np.ones(len(points), np.float32)])
    np.testing.assert_array_equal(
        deeplo.scan_maps(with_reflectance, projection, NormalParams(window_cols=5))[0], vertex
    )
    assert vertex.shape == (3, 26 * 2, 180)


@pytest.fixture(scope="module")
def generated_pair(street_scans) -> dict:
    """Maps of two simulated HDL-64E scans of a street and their true ``T_t_t1`` (0.8 m, 1.5 deg of yaw)."""
    points_t, points_t1, truth = street_scans
    vertex_t, normal_t = deeplo.scan_maps(points_t)
    vertex_t1, _ = deeplo.scan_maps(points_t1)
    return {"vertex_t": vertex_t, "normal_t": normal_t, "vertex_t1": vertex_t1, "truth": truth}


def pose_error(truth: np.ndarray, estimate: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (deg) of ``inv(truth) @ estimate``."""
    difference = invert(truth) @ estimate
    return float(np.linalg.norm(difference[:3, 3])), float(
        np.degrees(Rotation.from_matrix(difference[:3, :3]).magnitude())
    )


def icp_loss(pair: dict, pose: np.ndarray) -> float:
    """The training loss's L_icp of a pose on the pair."""
    tensors = [torch.from_numpy(pair[k])[None] for k in ("vertex_t", "normal_t", "vertex_t1")]
    return float(unsupervised_terms(*tensors, torch.from_numpy(pose)[None].float(), ProjectionParams())["icp"])


def test_refinement_recovers_a_known_motion_from_half_a_metre_and_two_degrees_off(generated_pair):
    truth, rng = generated_pair["truth"], np.random.default_rng(1)
    maps_of_pair = [generated_pair[k] for k in ("vertex_t", "normal_t", "vertex_t1")]
    for _ in range(4):  # random directions of the offset, each 0.5 m and 2 deg
        offset = [
            direction / np.linalg.norm(direction) * size
            for direction, size in ((rng.normal(size=3), 0.5), (rng.normal(size=3), 2.0))
        ]
        start = truth @ pose_from_euler(offset[0], offset[1], degrees=True)
        assert pose_error(truth, start)[0] > 0.49
        refined, _ = refine(*maps_of_pair, start, ProjectionParams(), RefineParams(iterations=20))
        translation, rotation = pose_error(truth, refined)
        assert translation < 0.01 and rotation < 0.05, (translation, rotation)
        # it minimises the training loss itself, down to the truth's (which jumps by ~3% under mm-sized moves:
        # projective association is piecewise constant)
        assert (
            icp_loss(generated_pair, refined)
            < 1.05 * icp_loss(generated_pair, truth)
            < 0.2 * icp_loss(generated_pair, start)
        )


@pytest.mark.parametrize("plane_weight", [0.0, RefineParams.plane_weight])
def test_the_solvers_normal_equations_are_those_of_the_losss_association(generated_pair, plane_weight):
    """`refine.normal_equations` against the same sums built from `deeplo.training.losses.associate` in torch, on 1
    and 2 threads."""
    from concurrent.futures import ThreadPoolExecutor

    from deeplo.maps.projection import _constants
    from deeplo.odometry.refine import normal_equations
    from deeplo.training.losses import associate

    params, projection = RefineParams(plane_weight=plane_weight), ProjectionParams()
    points = generated_pair["vertex_t1"].reshape(3, -1)
    points = np.ascontiguousarray(points[:, np.abs(points).sum(0) > 0])
    pose = generated_pair["truth"] @ pose_from_euler([0.3, -0.1, 0.05], [0.5, 0.2, -1.0], degrees=True)
    for gate in (params.initial_distance, params.max_distance):
        pairs = associate(
            *(torch.from_numpy(generated_pair[k])[None] for k in ("vertex_t", "normal_t")),
            torch.from_numpy(points)[None],
            torch.from_numpy(pose)[None].float(),
            projection,
        )
        kept = pairs.kept(gate)[0]
        normal, moved, residual = (
            value[0][..., kept].double() for value in (pairs.normal, pairs.moved, pairs.residual)
        )
        jacobian = torch.cat([normal, torch.linalg.cross(moved, normal, dim=0)])
        weight = (normal * moved).sum(0).abs() ** plane_weight / residual.abs().clamp_min(params.l1_floor)
        expected = ((jacobian * weight) @ jacobian.T).numpy(), ((jacobian * weight) @ residual).numpy()
        equations = (
            generated_pair["vertex_t"],
            generated_pair["normal_t"],
            points,
            pose,
            (*_constants(projection), projection.wraps),
            gate,
            params,
        )
        with ThreadPoolExecutor(2) as pool:
            results = [normal_equations(*equations), normal_equations(*equations, pool)]
        (hessian, gradient, count, absolute), again = results
        assert count == int(kept.sum()) > 10000
        np.testing.assert_allclose(absolute, float(residual.abs().sum()), rtol=1e-4)
        np.testing.assert_allclose(hessian, expected[0], rtol=1e-4, atol=1e-6 * np.abs(expected[0]).max())
        np.testing.assert_allclose(gradient, expected[1], rtol=1e-4, atol=1e-6 * np.abs(expected[1]).max())
        for mine, other in zip(results[0], again, strict=True):
            np.testing.assert_array_equal(mine, other)  # the chunks are summed in one order on any number of threads


@pytest.mark.parametrize("offset", [2.5, -1.75])
def test_refinement_needs_the_coarse_gate_from_metres_off(generated_pair, offset):
    truth = generated_pair["truth"]
    start = truth @ pose_from_euler([offset, 0.0, 0.0], [0.0, 0.0, 0.0])
    maps_of_pair = [generated_pair[k] for k in ("vertex_t", "normal_t", "vertex_t1")]
    coarse, _ = refine(*maps_of_pair, start, ProjectionParams(), RefineParams(iterations=20))
    fixed, _ = refine(*maps_of_pair, start, ProjectionParams(), RefineParams(iterations=20, initial_distance=1.0))
    assert pose_error(truth, coarse)[0] < 0.01 and pose_error(truth, fixed)[0] > 0.05


def test_a_turn_of_a_fraction_of_a_pixel_is_the_objectives_minimum_from_either_side():
    """On KITTI 00 11-60 both deeplo and KISS-ICP turn 5-8 % less than the ground truth per pair (docs/results.md); on a
    simulated pair with exact truth, a 0.2 deg turn (0.4 of a 0.5 deg pixel) is no such minimum: the minimum
    from no turn and from twice the turn is the same and within 2 % of the truth, and the default stopping rule
    ends within 6 % of it (5.7 % measured)."""
    from deeplo.synth.kitti import simulate_hdl64
    from deeplo.synth.scene import build_street

    scene = build_street(np.column_stack([np.linspace(-60, 60, 241), np.zeros(241)]), seed=7)
    pose_t = pose_from_euler([0.0, 0.0, 1.73], [0.0, 0.0, 0.0])
    truth = pose_from_euler([0.9, 0.0, 0.0], [0.0, 0.0, 0.2], degrees=True)
    rng = np.random.default_rng(0)
    (vertex_t, normal_t), (vertex_t1, _) = (
        deeplo.scan_maps(simulate_hdl64(scene, pose, rng)) for pose in (pose_t, pose_t @ truth)
    )

    def turn(start_deg: float, params: RefineParams) -> float:
        start = pose_from_euler([0.9, 0.0, 0.0], [0.0, 0.0, start_deg], degrees=True)
        pose, _ = refine(vertex_t, normal_t, vertex_t1, start, ProjectionParams(), params)
        return float(np.degrees(Rotation.from_matrix(pose[:3, :3]).as_rotvec()[2]))

    converged = RefineParams(iterations=50, tolerance=1e-6)
    from_none, from_twice = turn(0.0, converged), turn(0.4, converged)
    assert abs(from_none - from_twice) < 1e-3 and abs(from_none - 0.2) < 0.004, (from_none, from_twice)
    assert abs(turn(0.0, RefineParams()) - 0.2) < 0.012


# --- the local map ----------------------------------------------------------------------------------------------------


def test_a_scan_rendered_from_its_own_pose_is_its_own_maps_and_the_map_is_nearest_wins(generated_pair):
    vertex, normal = generated_pair["vertex_t"], generated_pair["normal_t"]
    somewhere = pose_from_euler([30.0, -4.0, 1.0], [1.0, -2.0, 40.0], degrees=True)
    local_map = LocalMap(2, ProjectionParams(), NormalParams())
    local_map.add(vertex, somewhere)
    rendered, rendered_normal = local_map.render(somewhere)
    np.testing.assert_allclose(rendered, vertex, atol=1e-4)  # float64 moves there and back
    assert (np.abs(rendered).sum(0) > 0).sum() == (np.abs(vertex).sum(0) > 0).sum()
    np.testing.assert_allclose(rendered_normal, normal, atol=1e-3)
    # the next scan, 0.8 m on, seen from its own (true) pose: its pixels are its own or the nearer of the two
    later = somewhere @ generated_pair["truth"]
    local_map.add(generated_pair["vertex_t1"], later)
    both, _ = local_map.render(later)
    own = generated_pair["vertex_t1"]
    own_range, both_range = np.linalg.norm(own, axis=0), np.linalg.norm(both, axis=0)
    assert (both_range[own_range > 0] <= own_range[own_range > 0] + 1e-3).all()
    assert (both_range > 0).sum() > (own_range > 0).sum()  # the earlier scan fills pixels this one left empty
    local_map.add(vertex, somewhere)  # a third scan: the oldest leaves
    assert len(local_map) == 2
    with pytest.raises(ValueError, match="at least one scan"):
        LocalMap(0, ProjectionParams(), NormalParams())


def test_the_local_maps_normals_are_those_of_its_rendered_vertex_map(generated_pair):
    local_map = LocalMap(2, ProjectionParams(), NormalParams())
    local_map.add(generated_pair["vertex_t"], np.eye(4))
    local_map.add(generated_pair["vertex_t1"], generated_pair["truth"])
    vertex, normal = local_map.render(pose_from_euler([0.4, 0.1, 0.0], [0.0, 0.0, 0.7], degrees=True))
    assert (np.abs(vertex).sum(0) > 0).mean() > 0.3
    np.testing.assert_array_equal(normal, compute_normals(vertex, NormalParams()))


def rotation_errors_on_a_generated_drive(folder: Path, seed: int, **options) -> tuple[float, float]:
    """Mean per-pair and end-point rotation error (deg) of `Odometry(**options)` on a generated 30-scan drive."""
    truth = write_kitti_sequence(folder, "00", n_frames=30, seed=seed)
    odometry = Odometry(**options)
    for path in kitti.open_sequence(folder, "00").scan_paths:
        odometry.register_frame(kitti.read_scan(path).points)
    poses = odometry.poses
    per_pair = [
        pose_error(t, p)[1] for t, p in zip(invert(truth[:-1]) @ truth[1:], invert(poses[:-1]) @ poses[1:], strict=True)
    ]
    return float(np.mean(per_pair)), pose_error(truth[-1], poses[-1])[1]


def test_the_local_map_halves_the_heading_drift_of_scan_to_scan_on_a_generated_drive(tmp_path):
    (pair_1, end_1), (pair_map, end_map) = (
        rotation_errors_on_a_generated_drive(tmp_path / str(frames), 2, local_map=frames)
        for frames in (1, DEFAULT_LOCAL_MAP)
    )
    assert pair_map < 0.7 * pair_1 and end_map < 0.6 * end_1, (pair_1, end_1, pair_map, end_map)  # 0.0047 / 0.0078 deg


def test_the_plane_weight_halves_the_rotation_error_per_pair_of_the_unweighted_objective(tmp_path):
    (unweighted, _), (weighted, _) = (
        rotation_errors_on_a_generated_drive(tmp_path / str(weight), 0, plane_weight=weight)
        for weight in (0.0, RefineParams.plane_weight)
    )
    assert weighted < 0.6 * unweighted, (weighted, unweighted)  # measured 0.0043 against 0.0095 deg
    with pytest.raises(ValueError, match="plane_weight"):
        RefineParams(plane_weight=-1.0)


# --- deeplo.Odometry and `pipe odometry` -----------------------------------------------------------------------------


def pipe(*args) -> Result:
    return CliRunner().invoke(main, [str(a) for a in args])


def kitti_copy(source: Path, folder: Path) -> Path:
    """A writable copy of a KITTI dataset folder (sequence 00 and its poses)."""
    shutil.copytree(source / "sequences", folder / "sequences")
    shutil.copytree(source / "poses", folder / "poses")
    return folder


def test_cli_writes_what_register_frame_returns_in_files_the_readers_and_evo_take(real_kitti_root, tmp_path):
    result = pipe("odometry", "--root", real_kitti_root, "--sequences", "00", "--out", tmp_path)
    assert result.exit_code == 0, result.output
    assert "odometry: 6 frames in" in result.output and " Hz" in result.output
    sequence = kitti.open_sequence(real_kitti_root, "00")
    odometry = Odometry()
    returned = np.array(
        [
            odometry.register_frame(kitti.correct_elevation(kitti.read_scan(p).points), t)  # the default
            for p, t in zip(sequence.scan_paths, sequence.timestamps, strict=True)
        ]
    )
    np.testing.assert_array_equal(returned, odometry.poses)
    expected = kitti.velo_to_cam(odometry.poses, sequence.velo_to_cam)  # camera 0, as the devkit wants
    lines = (tmp_path / "00.txt").read_text().splitlines()
    assert len(lines) == 6 and all(len(line.split()) == 12 for line in lines)
    poses, _ = read_kitti_poses(tmp_path / "00.txt")
    np.testing.assert_allclose(poses, expected, atol=1e-12)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)
    np.testing.assert_array_equal(np.loadtxt(tmp_path / "00.frames.txt", dtype=np.int64), sequence.scan_indices)
    times, tum = read_tum_poses(tmp_path / "00.tum")
    np.testing.assert_allclose(times, sequence.timestamps, atol=1e-9)
    np.testing.assert_allclose(tum, expected, atol=1e-9)
    # the motion is that of the car: about 0.8 m forward a frame (camera z) at the start of KITTI 00
    assert 0.3 < np.linalg.norm(poses[-1][:3, 3]) / 5 < 1.5
    evo = pytest.importorskip("evo.tools.file_interface", reason="evo (optional test dependency) is not installed")
    np.testing.assert_allclose(
        np.array(evo.read_kitti_poses_file(str(tmp_path / "00.txt")).poses_se3), expected, atol=1e-12
    )
    np.testing.assert_allclose(evo.read_tum_trajectory_file(str(tmp_path / "00.tum")).timestamps, times)


def test_cli_without_a_checkpoint_never_imports_torch(real_kitti_root, tmp_path):
    code = (
        "import sys; from pipelines.cli import main; main(sys.argv[1:], standalone_mode=False); "
        "print('torch' in sys.modules)"
    )
    result = subprocess.run(
        [
            sys.executable,
            "-c",
            code,
            "odometry",
            "--root",
            str(real_kitti_root),
            "--sequences",
            "00",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert result.stdout.strip().splitlines()[-1] == "False" and (tmp_path / "00.txt").is_file()


def test_cli_plane_weight_is_the_apis(real_kitti_root, tmp_path):
    result = pipe("odometry", "--root", real_kitti_root, "--sequences", "00", "--out", tmp_path, "--plane-weight", 0)
    assert result.exit_code == 0 and "(local map of 5, plane weight 0)" in result.output, result.output
    sequence = kitti.open_sequence(real_kitti_root, "00")
    scans = [kitti.correct_elevation(kitti.read_scan(path).points) for path in sequence.scan_paths]
    unweighted, weighted = Odometry(plane_weight=0.0), Odometry()
    for scan in scans:
        unweighted.register_frame(scan), weighted.register_frame(scan)
    poses, _ = read_kitti_poses(tmp_path / "00.txt")
    np.testing.assert_allclose(poses, kitti.velo_to_cam(unweighted.poses, sequence.velo_to_cam), atol=1e-12)
    assert np.abs(weighted.poses - unweighted.poses).max() > 1e-4


def test_odometry_with_a_checkpoint_starts_from_the_network_and_refine_0_keeps_its_output(generated_pair, tmp_path):
    torch.manual_seed(0)
    config = ModelConfig(width=8, blocks=(1, 1), feature=32, hidden=16, groups=4)
    path = tmp_path / "tiny.pt"
    torch.save(
        {
            "model": DeepLO(config).state_dict(),
            "architecture": config.as_dict(),
            "projection": ProjectionParams().as_dict(),
            "normals": NormalParams().as_dict(),
        },
        path,
    )
    clouds = [generated_pair["vertex_t"].reshape(3, -1).T, generated_pair["vertex_t1"].reshape(3, -1).T]
    network = Odometry(checkpoint=path, refine=0)
    for cloud in clouds:
        network.register_frame(cloud)
    frames = [np.concatenate(deeplo.scan_maps(cloud)) for cloud in clouds]
    np.testing.assert_allclose(network.poses[1], predict_pair(network.model, *frames), atol=1e-9)
    refined = Odometry(checkpoint=path, refine=20)
    for cloud in clouds:
        refined.register_frame(cloud)
    assert (
        pose_error(generated_pair["truth"], refined.poses[1])[0]
        < 0.01
        < pose_error(generated_pair["truth"], network.poses[1])[0]
    )
    with pytest.raises(ValueError, match="was trained on"):
        Odometry(checkpoint=path, projection=ProjectionParams(fov_up=3.0))


def test_bad_input_is_one_line_naming_the_file(real_kitti_root, tmp_path):
    root = kitti_copy(real_kitti_root, tmp_path / "dataset")
    velodyne = root / "sequences" / "00" / "velodyne"
    (velodyne / "000003.bin").unlink()
    (velodyne / "000003.bin").mkdir()  # passes the size check, cannot be read: found only mid-stream
    result = pipe("odometry", "--root", root, "--sequences", "00", "--out", tmp_path / "out")
    assert (
        result.exit_code == 1
        and result.output.strip().splitlines()[-1]
        == f"Error: {velodyne / '000003.bin'}: cannot be read (Is a directory)"
    )
    assert not (tmp_path / "out" / "00.txt").exists()
    (velodyne / "000003.bin").rmdir()
    (velodyne / "000003.bin").write_bytes(b"\0" * 17)
    result = pipe("odometry", "--root", root, "--sequences", "00", "--out", tmp_path / "out")
    assert result.exit_code == 1 and f"Error: {velodyne / '000003.bin'}: size 17 bytes" in result.output
    for scan in velodyne.iterdir():
        scan.unlink()
    result = pipe("odometry", "--root", root, "--sequences", "00", "--out", tmp_path / "out")
    assert result.exit_code == 1 and result.output.strip() == f"Error: {velodyne}: no .bin scans"
    assert "Traceback" not in result.output


@pytest.fixture(scope="module")
def real_scans(real_kitti_root) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """The six real scans as `pipe odometry` reads them, their timestamps and `Odometry`'s poses of them."""
    sequence = kitti.open_sequence(real_kitti_root, "00")
    scans = [kitti.correct_elevation(kitti.read_scan(path).points) for path in sequence.scan_paths]
    return scans, sequence.timestamps, registered(scans, sequence.timestamps).poses


def registered(scans: list[np.ndarray], timestamps: np.ndarray) -> Odometry:
    odometry = Odometry()
    for scan, timestamp in zip(scans, timestamps, strict=True):
        odometry.register_frame(scan, float(timestamp))
    return odometry


def test_a_repeated_scan_is_reported_and_the_poses_after_it_are_as_without_it(real_kitti_root, real_scans, tmp_path):
    root = kitti_copy(real_kitti_root, tmp_path / "dataset")
    velodyne = root / "sequences" / "00" / "velodyne"
    shutil.copy(velodyne / "000002.bin", velodyne / "000003.bin")
    result = pipe("odometry", "--root", root, "--sequences", "00", "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    assert (
        "odometry: 00: input: 1 repeated (frame 3); 0 still; 0 empty; 0 out of order; those frames have the "
        "predicted pose"
    ) in result.output
    poses, _ = read_kitti_poses(tmp_path / "out" / "00.txt")
    clean = kitti.velo_to_cam(real_scans[2], kitti.open_sequence(real_kitti_root, "00").velo_to_cam)
    moved = np.linalg.norm(poses[:, :3, 3] - clean[:, :3, 3], axis=1)  # 0, 0, 0, 0.02 (predicted), 0.003, 0.002 m
    assert moved[3] < 0.05 and moved[4:].max() < 0.01, moved
    assert "per scan: read " in result.output and "refinement iterations on average" in result.output


@pytest.mark.parametrize("broken", ["still", "empty", "out of order"])
def test_broken_scans_are_reported_and_the_trajectory_stays_on_course(real_scans, broken):
    scans, timestamps, clean = real_scans
    scans, timestamps = list(scans), timestamps.copy()
    if broken == "still":  # scan 2 again with millimetres of noise: not identical, but no motion at 8 m/s
        noise = np.random.default_rng(0).normal(0.0, 0.002, (len(scans[2]), 3)).astype(np.float32)
        scans[3] = scans[2] + np.column_stack([noise, np.zeros(len(noise), np.float32)])
    elif broken == "empty":
        scans[3] = scans[3][:50]
    else:  # scans 2 and 3 swapped, timestamps and all
        scans[2], scans[3], timestamps[[2, 3]] = scans[3], scans[2], timestamps[[3, 2]]
        clean = clean[[0, 1, 3, 2, 4, 5]]
    odometry = registered(scans, timestamps)
    assert odometry.anomalies == {
        kind: [3] if kind == broken else [] for kind in ("repeated", "still", "empty", "out of order")
    }
    moved = np.linalg.norm(odometry.poses[:, :3, 3] - clean[:, :3, 3], axis=1)
    assert moved[3] < (0.01 if broken == "out of order" else 0.05) and moved[4:].max() < 0.01, moved


def test_refine_and_local_map_defaults_are_the_libraries():
    help_text = " ".join(pipe("odometry", "--help").output.split())
    assert (
        "iterations of test-time refinement per scan, at most (0: the network's output as it is). Default: "
        f"{DEFAULT_REFINE}." in help_text
    )
    assert f"(1: the previous scan alone). Default: {DEFAULT_LOCAL_MAP}." in help_text
    assert f"unweighted mean). Default: {RefineParams.plane_weight}." in help_text


def test_dataloader_without_the_kiss_extra_says_what_to_install(real_kitti_root, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "kiss_icp.datasets", None)  # as if kiss-icp were not installed
    result = pipe(
        "odometry", "--dataloader", "kitti", "--root", real_kitti_root, "--sequences", "00", "--out", tmp_path
    )
    assert result.exit_code == 1 and result.output.strip() == (
        "Error: --dataloader reads scans through KISS-ICP's dataloaders: pip install 'deeplo[kiss]'"
    )


def test_dataloader_reads_through_kiss_icp(real_kitti_root, tmp_path):
    pytest.importorskip("kiss_icp.datasets", reason="kiss-icp (the kiss extra) is not installed")
    result = pipe(
        "odometry", "--dataloader", "kitti", "--root", real_kitti_root, "--sequences", "00", "--out", tmp_path / "kiss"
    )
    assert result.exit_code == 0, result.output
    through_kiss, _ = read_kitti_poses(
        tmp_path / "kiss" / "00.txt"
    )  # camera 0 too (the dataloader's apply_calibration)
    for correction, tolerance in ((True, 1e-3), (False, 0.1)):  # KISS-ICP corrects KITTI's elevation by 0.205 deg
        options = ["--kitti-correction" if correction else "--no-kitti-correction"]
        assert (
            pipe(
                "odometry", "--root", real_kitti_root, "--sequences", "00", "--out", tmp_path / "ours", *options
            ).exit_code
            == 0
        )
        ours, _ = read_kitti_poses(tmp_path / "ours" / "00.txt")
        assert np.abs(through_kiss[:, :3, 3] - ours[:, :3, 3]).max() < tolerance
    folder = tmp_path / "generic"
    folder.mkdir()
    for scan in sorted((real_kitti_root / "sequences" / "00" / "velodyne").iterdir())[:3]:
        shutil.copy(scan, folder / scan.name)
    result = pipe("odometry", "--dataloader", "generic", "--root", folder, "--out", tmp_path / "generic_out")
    assert result.exit_code == 0, result.output
    assert len((tmp_path / "generic_out" / "generic.txt").read_text().splitlines()) == 3
    assert not (tmp_path / "generic_out" / "generic.tum").exists()  # a folder of scans has no timestamps
    result = pipe("odometry", "--dataloader", "nope", "--root", folder, "--out", tmp_path / "x")
    assert result.exit_code == 1 and "unknown dataloader 'nope'" in result.output


def test_ingest_scans_writes_the_store_ingest_kitti_writes_and_train_runs_on_it(tmp_path):
    pytest.importorskip("kiss_icp.datasets", reason="kiss-icp (the kiss extra) is not installed")
    root = tmp_path / "dataset"
    write_kitti_sequence(root, "00", n_frames=6, seed=3)
    url, reference = str(tmp_path / "scans.zarr"), str(tmp_path / "kitti.zarr")
    result = pipe(
        "ingest-scans", "--dataloader", "kitti", "--root", root, "--sequences", "00", "--out", url, "--dask-workers", 1
    )
    assert result.exit_code == 0, result.output
    assert (
        pipe("ingest-kitti", "--root", root, "--sequences", "00", "--out", reference, "--dask-workers", 1).exit_code
        == 0
    )
    ours, theirs = open_group(url, "00"), open_group(reference, "00")
    assert {k: v for k, v in ours.attrs.items() if k in PARAMETER_KEYS} == {
        k: v for k, v in theirs.attrs.items() if k in PARAMETER_KEYS
    }
    np.testing.assert_allclose(ours["pose"][:], theirs["pose"][:], atol=1e-6)  # the dataloader's ground truth
    np.testing.assert_allclose(ours["timestamp"][:], theirs["timestamp"][:])
    assert ours["done"][:].all() and ours.attrs["dataloader"] == "kitti"
    # the maps are those of the dataloader's scans (KISS-ICP corrects KITTI's elevation by 0.2 deg): close, not equal
    assert 0 < np.median(np.abs(ours["vertex"][2] - theirs["vertex"][2])) < 0.05
    run = tmp_path / "run"
    result = pipe(
        "train",
        "--data",
        f"{url}:00",
        "--mode",
        "sup",
        "--max-steps",
        1,
        "--batch-size",
        2,
        "--loader-workers",
        0,
        "--device",
        "cpu",
        "--out",
        run,
    )
    assert result.exit_code == 0, result.output
    assert (run / "last.pt").is_file()
    folder = tmp_path / "generic"  # no ground truth: NaN poses; a bad dataloader name is one line
    folder.mkdir()
    result = pipe("ingest-scans", "--dataloader", "generic", "--root", folder, "--out", url, "--dask-workers", 1)
    assert result.exit_code == 1 and result.output.count("\n") == 1 and str(folder) in result.output
