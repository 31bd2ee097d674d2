"""`pipe infer` and `pipe evaluate`: published cross-checks through the CLI, trajectory files, baselines.

Generated data: stores whose ``pose`` arrays come from the synthetic vehicle path (no maps
needed for evaluation), and a small ingested sample for the network path.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from deeplo.evaluate import read_kitti_poses, velo_to_cam, write_kitti_poses
from deeplo.evaluate.trajectories import GroupPoses, chain, group_poses, read_trajectory, write_trajectory
from deeplo.geometry.se3 import euler_from_pose, pose_from_euler, relative
from deeplo.io import store
from deeplo.io.formats import kitti, robotcar
from deeplo.io.store import FrameTable, GroupLayout, MapCodec
from deeplo.io.submaps import T_VEHICLE_ROBOT
from deeplo.maps.normals import NormalParams
from deeplo.maps.projection import ProjectionParams
from deeplo.network.model import DeepLO, ModelConfig
from deeplo.odometry.baselines import constant_velocity, identity, kiss_icp_available, motion_alignment, run_baseline
from deeplo.synth.kitti import velo_to_cam0
from deeplo.synth.trajectory import vehicle_path
from pipelines import evaluate, infer, options
from pipelines.cli import main
from tests.helpers import reference_data, shared_dataset

for stage in (evaluate, infer):  # until pipelines/cli.py registers them
    if stage.command.name not in main.commands:
        main.add_command(stage.command)


def run(*args: str):
    result = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result


def refusal(*args: str) -> str:
    """The one error line of a command that must refuse (exit 1, no traceback)."""
    result = CliRunner().invoke(main, [str(a) for a in args])
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit), (result.output, result.exception)
    assert "Traceback" not in result.output and "weights_only" not in result.output, result.output
    (line,) = [line for line in result.output.splitlines() if line.startswith("Error: ")]
    return line


def pose_store(path: Path, groups: dict[str, int], kitti: bool = True, source_index: np.ndarray | None = None) -> str:
    """A store of groups with synthetic ground-truth poses (maps left unwritten)."""
    url = str(path)
    layout = GroupLayout(ProjectionParams(), NormalParams(), MapCodec())
    for seed, (name, n) in enumerate(groups.items()):
        index = np.arange(n) if source_index is None else source_index
        frames = FrameTable(vehicle_path(n, seed=seed), np.arange(n) * 0.1, index)
        attributes = {"dataset": "kitti" if kitti else "oxford"}
        if kitti:
            attributes["velo_to_cam"] = velo_to_cam0().tolist()
        store.prepare_group(url, name, layout, frames, attributes)
    store.finalize(url)
    return url


# --- published numbers, through the CLI ---------------------------------------------------------


def test_evaluate_reproduces_kitti_odom_eval_example_0(tmp_path):
    data = reference_data("kitti-odom-eval")
    out = tmp_path / "eval"
    args = (
        "evaluate",
        "--pred",
        data / "result" / "example_0",
        "--data",
        data / "gt_poses",
        "--sequences",
        "09,10",
        "--align",
        "sim3",
        "--out",
        out,
    )
    assert refusal(*args) == (
        f"Error: {data / 'result/example_0/09.txt'}: 1589 poses, but the ground truth "
        f"{data / 'gt_poses'}/09 has 1591 frames (1589 shared); --allow-partial scores the shared frames only"
    )
    run(*args, "--allow-partial")  # the example skips frames, as kitti-odom-eval allows
    numbers = json.loads((out / "metrics.json").read_text())["methods"]["example_0"]["sequences"]
    published = {
        "09": (2.884112511407129, 0.24905618674615418, 8.38661922878607, 0.34341307706920193),
        "10": (3.297839536933298, 0.3045899519453301, 6.630158107185018, 0.04735256371856307),
    }
    for sequence, (t_rel, r_rel, ate, rpe) in published.items():
        n = numbers[sequence]
        assert n["t_rel"] == pytest.approx(t_rel, rel=5e-4)
        assert n["r_rel"] == pytest.approx(r_rel, rel=5e-4)
        assert n["ate"]["rmse"] == pytest.approx(ate, rel=5e-4)
        assert n["rpe"]["translation"]["mean"] == pytest.approx(rpe, rel=5e-4)
    table = (out / "table.md").read_text()
    assert "| example_0 | 2.88 | 0.25 | 3.30 | 0.30 |" in table
    assert "Partial (--allow-partial): example_0 09: 1589 of 1591 ground-truth frames scored" in table
    assert numbers["09"]["partial"] == "1589 of 1591 ground-truth frames scored"
    assert (out / "table.csv").read_text().startswith("Method,09 t_rel,09 r_rel,10 t_rel")
    for name in (
        "trajectories_09.png",
        "errors_vs_length_10.png",
        "errors_vs_length.png",
        "frame_errors_09_example_0.png",
    ):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_evaluate_reproduces_evo_ape(tmp_path):
    data = reference_data("evo-kitti00-trajectories")
    (tmp_path / "gt").mkdir()
    shutil.copy(data / "KITTI_00_gt.txt", tmp_path / "gt" / "00.txt")
    preds = []
    for method in ("ORB", "SPTAM"):
        (tmp_path / method).mkdir()
        shutil.copy(data / f"KITTI_00_{method}.txt", tmp_path / method / "00.txt")
        preds += ["--pred", tmp_path / method]
    run("evaluate", *preds, "--data", tmp_path / "gt", "--sequences", "00", "--out", tmp_path / "eval")
    methods = json.loads((tmp_path / "eval" / "metrics.json").read_text())["methods"]
    assert methods["ORB"]["sequences"]["00"]["ate"]["rmse"] == pytest.approx(1.3034497145650266, rel=5e-5)
    assert methods["SPTAM"]["sequences"]["00"]["ate"]["rmse"] == pytest.approx(3.738487907582613, rel=5e-5)


# --- trajectory files -------------------------------------------------------------------------------


def test_writer_camera_velodyne_round_trip(tmp_path):
    url = pose_store(tmp_path / "kitti.zarr", {"00": 50})
    group = group_poses(url, "00")
    poses = np.linalg.inv(group.ground_truth[0]) @ group.ground_truth
    paths = write_trajectory(tmp_path / "out", group, poses)
    written, frames = read_kitti_poses(paths["txt"])
    np.testing.assert_array_equal(frames, np.arange(50))
    np.testing.assert_allclose(written, velo_to_cam(poses, velo_to_cam0()), atol=1e-12)
    back, rows = read_trajectory(paths["txt"], group)
    np.testing.assert_allclose(back, poses, atol=1e-12)
    np.testing.assert_array_equal(np.load(paths["npy"]), poses)
    tum = np.loadtxt(paths["tum"])
    np.testing.assert_allclose(tum[:, 0], group.timestamp)
    np.testing.assert_allclose(tum[:, 1:4], written[:, :3, 3], atol=1e-12)


def test_writer_sensor_frame_and_frame_numbers(tmp_path):
    index, name = np.arange(0, 600, 2), "2014-05-14-13-50-20"  # RobotCar submaps: every few scans
    url = pose_store(tmp_path / "oxford.zarr", {name: 300}, kitti=False, source_index=index)
    group = group_poses(url, name)
    assert group.plane == "xy"
    paths = write_trajectory(tmp_path / "out", group, group.ground_truth)
    assert {len(line.split()) for line in paths["txt"].read_text().splitlines()} == {12}
    np.testing.assert_array_equal(np.loadtxt(paths["frames"], dtype=np.int64), index)
    written, frames = read_kitti_poses(paths["txt"])
    np.testing.assert_array_equal(frames, index)  # from the sidecar <name>.frames.txt
    np.testing.assert_allclose(written, group.ground_truth, atol=1e-12)
    assert np.array_equal(read_trajectory(paths["txt"], group)[1], np.arange(300))
    run("evaluate", "--pred", tmp_path / "out", "--data", url, "--sequences", name, "--out", tmp_path / "eval")
    numbers = json.loads((tmp_path / "eval" / "metrics.json").read_text())["methods"]["out"]["sequences"][name]
    assert numbers["frames"] == 300 and numbers["segments"] > 0
    assert numbers["t_rel"] == pytest.approx(0.0, abs=1e-9)


def test_parse_groups():
    assert options.parse_groups("09,10") == ["09", "10"]
    assert options.parse_groups("00-02, 2014-05-14-13-50-20") == ["00", "01", "02", "2014-05-14-13-50-20"]


def test_perfect_predictor_scores_zero(tmp_path):
    url = pose_store(tmp_path / "kitti.zarr", {"09": 400, "10": 300})
    for name in ("09", "10"):  # ground truth through the writer, as infer writes predictions
        group = group_poses(url, name)
        write_trajectory(tmp_path / "perfect", group, chain(group.relative_ground_truth()))
        (tmp_path / "poses").mkdir(exist_ok=True)
        write_kitti_poses(tmp_path / "poses" / f"{name}.txt", group.to_output(group.ground_truth))
    for gt in (url, tmp_path / "poses"):  # a store and a KITTI poses folder
        out = tmp_path / "eval" / Path(gt).name
        run(
            "evaluate",
            "--pred",
            tmp_path / "perfect",
            "--data",
            gt,
            "--sequences",
            "09,10",
            "--align",
            "none",
            "--out",
            out,
        )
        entry = json.loads((out / "metrics.json").read_text())["methods"]["perfect"]
        assert entry["overall"]["segments"] > 0
        assert entry["overall"]["t_rel"] == pytest.approx(0.0, abs=1e-9)
        assert entry["overall"]["r_rel"] == pytest.approx(0.0, abs=1e-4)  # acos of chaining round-off: ~1e-5
        for numbers in entry["sequences"].values():
            assert numbers["ate"]["rmse"] == pytest.approx(0.0, abs=1e-9)
            assert numbers["rpe"]["translation"]["rmse"] == pytest.approx(0.0, abs=1e-9)


def test_baselines(tmp_path):
    url = pose_store(tmp_path / "kitti.zarr", {"00": 200})
    group = group_poses(url, "00")
    np.testing.assert_array_equal(identity(group), np.tile(np.eye(4), (200, 1, 1)))
    poses = constant_velocity(group)
    motions = relative(poses[:-1], poses[1:])
    np.testing.assert_allclose(motions, np.repeat(motions[:1], 199, axis=0), atol=1e-9)
    mean_step = np.linalg.norm(group.relative_ground_truth()[:, :3, 3].mean(axis=0))
    assert np.linalg.norm(motions[0, :3, 3]) == pytest.approx(mean_step)
    with pytest.raises(ValueError, match="unknown baseline"):
        run_baseline("zero", group)


def test_stereo_vo_is_the_vo_in_the_robot_frame_and_never_extrapolated(tmp_path):
    name = "2014-05-14-13-50-20"
    url = pose_store(tmp_path / "oxford.zarr", {name: 100}, kitti=False)  # robot-frame poses, 10 Hz
    group = group_poses(url, name)
    stereo = group.ground_truth[20:71] @ T_VEHICLE_ROBOT  # the stereo camera (vehicle) frame, over rows 20..70 only
    motion = relative(stereo[:-1], stereo[1:])
    times = np.rint(group.timestamp[20:71] * 1e6).astype(np.int64)
    robotcar.write_vo(
        tmp_path / "raw" / name / "vo" / "vo.csv",
        robotcar.VoData(times[1:], times[:-1], motion[:, :3, 3], euler_from_pose(motion)),
    )
    result = run(
        "infer",
        "--baseline",
        "stereo-vo",
        "--data",
        url,
        "--sequences",
        name,
        "--out",
        tmp_path / "vo",
        "--root",
        tmp_path / "raw",
    )
    assert "49 frames outside its data, left out" in result.output
    poses = np.load(tmp_path / "vo" / f"{name}.npy")
    assert np.isnan(poses[:20]).all() and np.isnan(poses[71:]).all()
    expected = np.linalg.inv(group.ground_truth[20]) @ group.ground_truth[20:71]
    np.testing.assert_allclose(poses[20:71], expected, atol=1e-9)
    written, frames = read_kitti_poses(tmp_path / "vo" / f"{name}.txt")
    np.testing.assert_array_equal(frames, np.arange(20, 71))
    assert len(np.loadtxt(tmp_path / "vo" / f"{name}.tum")) == 51


def test_evo_reads_the_trajectory_files_as_they_are(tmp_path):
    file_interface = pytest.importorskip(
        "evo.tools.file_interface", reason="evo (optional test dependency) not installed"
    )
    url = pose_store(tmp_path / "kitti.zarr", {"00": 50}, source_index=np.arange(11, 61))  # a partial KITTI sequence
    group = group_poses(url, "00")
    poses = np.linalg.inv(group.ground_truth[0]) @ group.ground_truth
    poses[[0, 7]] = np.nan  # rows a method has no pose for
    poses = np.linalg.inv(poses[1]) @ poses
    paths = write_trajectory(tmp_path / "out", group, poses)
    posed = np.setdiff1d(np.arange(50), [0, 7])
    kitti = file_interface.read_kitti_poses_file(str(paths["txt"]))
    np.testing.assert_allclose(np.array(kitti.poses_se3), group.to_output(poses[posed]), atol=1e-12)
    tum = file_interface.read_tum_trajectory_file(str(paths["tum"]))
    np.testing.assert_allclose(tum.timestamps, group.timestamp[posed], atol=1e-9)
    np.testing.assert_allclose(tum.positions_xyz, group.to_output(poses[posed])[:, :3, 3], atol=1e-12)
    back, rows = read_trajectory(paths["txt"], group)
    np.testing.assert_array_equal(rows, posed)
    np.testing.assert_allclose(back, poses[posed], atol=1e-12)


# --- pipe infer ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sample_store(tmp_path_factory) -> str:
    """A small ingested KITTI-format sample: 00 (12 scans) and 01 (6 scans)."""
    folder = tmp_path_factory.mktemp("sample")
    run("make-sample", "--out", folder, "--frames", 12, "--held-out-frames", 6, "--robotcar-length", 0)
    url = str(folder / "kitti.zarr")
    run("ingest-kitti", "--root", folder / "kitti", "--sequences", "00,01", "--out", url, "--dask-workers", 1)
    return url


def save_checkpoint(
    path: Path, model: DeepLO, config: ModelConfig, projection: ProjectionParams, normals: NormalParams
) -> Path:
    """A checkpoint as the trainer writes it, as far as inference reads it."""
    torch.save(
        {
            "model": model.state_dict(),
            "architecture": config.as_dict(),
            "projection": projection.as_dict(),
            "normals": normals.as_dict(),
        },
        path,
    )
    return path


def test_infer_writes_chained_trajectories(sample_store, tmp_path):
    config = ModelConfig(width=8, feature=32, hidden=16)
    torch.manual_seed(0)
    model = DeepLO(config)
    layout = store.read_layout(store.open_group(sample_store, "00"))
    save_checkpoint(tmp_path / "model.pt", model, config, layout.projection, layout.normals)
    result = run(
        "infer",
        "--checkpoint",
        tmp_path / "model.pt",
        "--data",
        sample_store,
        "--sequences",
        "00,01",
        "--out",
        tmp_path / "pred",
        "--batch-size",
        4,
        "--device",
        "cpu",
    )
    assert "frames/s" in result.output and "infer 00:" in result.output  # the summary and the progress bar
    for name, n in (("00", 12), ("01", 6)):
        group = group_poses(sample_store, name)
        poses = np.load(tmp_path / "pred" / f"{name}.npy")
        assert poses.shape == (n, 4, 4)
        np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)
        node = store.open_group(sample_store, name)
        frames = [np.concatenate([node["vertex"][i], node["normal"][i]])[None] for i in (n - 2, n - 1)]
        with torch.no_grad():
            t, q = model.eval()(*(torch.from_numpy(f) for f in frames))
        np.testing.assert_allclose(relative(poses[-2], poses[-1])[:3, 3], t[0].double().numpy(), atol=1e-5)
        np.testing.assert_allclose(read_trajectory(tmp_path / "pred" / f"{name}.txt", group)[0], poses, atol=1e-9)
    run("infer", "--baseline", "identity", "--data", sample_store, "--sequences", "01", "--out", tmp_path / "identity")
    run(
        "evaluate",
        "--pred",
        tmp_path / "pred",
        "--method",
        "DeepLO",
        "--pred",
        tmp_path / "identity",
        "--method",
        "identity",
        "--data",
        sample_store,
        "--sequences",
        "01",
        "--out",
        tmp_path / "eval",
    )
    assert "| identity |" in (tmp_path / "eval" / "table.md").read_text()


def test_infer_refine_takes_a_guess_to_the_true_motion(sample_store, tmp_path):
    """Test-time refinement of each pair from a guess 0.36 m and 1.1 deg off ends within centimetres of the truth."""
    from deeplo.odometry.infer import refine_motions
    from deeplo.odometry.refine import RefineParams

    truth = group_poses(sample_store, "00").ground_truth
    truth = relative(truth[:-1], truth[1:])
    guess = truth @ pose_from_euler([0.3, -0.2, 0.0], [0.0, 0.0, 0.02])
    refined = refine_motions(sample_store, "00", guess, RefineParams(iterations=20))
    errors = np.linalg.norm(relative(truth, refined)[:, :3, 3], axis=1)
    assert np.median(errors) < 0.02, errors
    result = run(
        "infer",
        "--baseline",
        "identity",
        "--refine",
        2,
        "--data",
        sample_store,
        "--sequences",
        "01",
        "--out",
        tmp_path / "refined",
    )
    assert "(identity; refined, at most 2 iterations a pair)" in result.output


def test_alignment_baseline_chains_the_alignments_motions(sample_store, tmp_path):
    """`pipe infer --baseline alignment`: each pair's motion is the quick recipe's alignment alone on the pair's maps
    (its accuracy: tests/test_model.py)."""
    result = run(
        "infer",
        "--baseline",
        "alignment",
        "--data",
        sample_store,
        "--sequences",
        "01",
        "--out",
        tmp_path / "pred",
        "--device",
        "cpu",
    )
    assert "(alignment, " in result.output and "frames/s on cpu" in result.output
    poses = np.load(tmp_path / "pred" / "01.npy")
    node = store.open_group(sample_store, "01")
    frames = [torch.from_numpy(np.concatenate([node["vertex"][i], node["normal"][i]])[None]) for i in (4, 5)]
    with torch.no_grad():
        t, q = motion_alignment()(*frames)
    motion = relative(poses[-2], poses[-1])
    np.testing.assert_allclose(motion[:3, 3], t[0].double().numpy(), atol=1e-6)
    np.testing.assert_allclose(
        motion[:3, :3], Rotation.from_quat(q[0].double().numpy(), scalar_first=True).as_matrix(), atol=1e-6
    )
    with pytest.raises(ValueError, match="reads the store's maps"):
        run_baseline("alignment", group_poses(sample_store, "01"))


def test_infer_refuses_maps_of_other_parameters_and_foreign_checkpoints(sample_store, tmp_path):
    config = ModelConfig(width=8, feature=32, hidden=16)
    layout = store.read_layout(store.open_group(sample_store, "01"))
    coarse = ProjectionParams(res_h=1.0, res_v=1.0)
    checkpoint = save_checkpoint(tmp_path / "coarse.pt", DeepLO(config), config, coarse, layout.normals)
    args = (
        "infer",
        "--checkpoint",
        checkpoint,
        "--data",
        sample_store,
        "--sequences",
        "01",
        "--out",
        tmp_path / "pred",
        "--device",
        "cpu",
    )
    assert refusal(*args) == (
        f"Error: {sample_store}:01 has projection {layout.projection.as_dict()}, "
        f"but {checkpoint} was trained on projection {coarse.as_dict()} (--allow-other-maps uses it anyway)"
    )
    assert not (tmp_path / "pred").exists()  # refused before anything is written
    run(*args, "--allow-other-maps")
    assert np.load(tmp_path / "pred" / "01.npy").shape == (6, 4, 4)

    unchecked = tmp_path / "unchecked.pt"  # weights without the parameters of their training maps
    torch.save({"model": DeepLO(config).state_dict(), "architecture": config.as_dict()}, unchecked)
    assert "records no projection and normal parameters" in refusal("infer", "--checkpoint", unchecked, *args[3:])
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(checkpoint.read_bytes()[:1000])
    assert refusal("infer", "--checkpoint", corrupt, *args[3:]).startswith(f"Error: {corrupt}: not a deeplo checkpoint")


@pytest.mark.skipif(not kiss_icp_available(), reason="the optional kiss-icp package is not installed")
def test_kiss_icp_baseline_gives_kiss_icp_pipelines_poses_on_real_kitti():
    from kiss_icp.datasets.kitti import KITTIOdometryDataset
    from kiss_icp.pipeline import OdometryPipeline

    root = shared_dataset("kitti-odometry-seq00-frames000011-000060")  # 50 real scans, frames 11-60
    sequence = kitti.open_sequence(root, "00")
    group = GroupPoses(
        "00",
        sequence.poses_velo,
        sequence.timestamps,
        sequence.scan_indices,
        sequence.velo_to_cam,
        str(root / "sequences" / "00"),
    )
    ours = run_baseline("kiss-icp", group)
    theirs = OdometryPipeline(KITTIOdometryDataset(root, "00"))  # what kiss_icp_pipeline --dataloader kitti runs
    theirs._run_pipeline()  # the registration loop of run(), without its result files
    assert theirs.config.data.deskew and theirs.config.mapping.voxel_size == 1.0  # its defaults, ours too
    np.testing.assert_allclose(ours, theirs.poses, atol=1e-9)
    motion = relative(ours[:-1], ours[1:])
    truth = relative(group.ground_truth[:-1], group.ground_truth[1:])
    assert np.linalg.norm(motion[:, :3, 3] - truth[:, :3, 3], axis=1).mean() < 0.03  # measured 2.64 cm


@pytest.mark.skipif(not kiss_icp_available(), reason="the optional kiss-icp package is not installed")
def test_kiss_icp_baseline(sample_store, tmp_path):
    run("infer", "--baseline", "kiss-icp", "--data", sample_store, "--sequences", "00", "--out", tmp_path)
    group = group_poses(sample_store, "00")
    poses = np.load(tmp_path / "00.npy")
    truth = np.linalg.inv(group.ground_truth[0]) @ group.ground_truth
    # 0.51 m measured: KISS-ICP slips along the generated street's ground rings while the car pulls away from rest
    # (0.5-0.9 m over its first 60 scans on seeds 0 and 1), and its KITTI scan correction bends the simulated scans
    assert np.abs(poses[:, :3, 3] - truth[:, :3, 3]).max() < 0.6
