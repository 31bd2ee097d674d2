"""`pipe build-oxford-submaps` end to end on generated RobotCar-format data, and the generator itself."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

import deeplo
from deeplo.evaluate.trajectories import group_poses
from deeplo.geometry.interpolation import PoseInterpolator
from deeplo.geometry.se3 import invert
from deeplo.io.catalog import CatalogError, layout as catalog_layout, load_catalog
from deeplo.io.formats import robotcar
from deeplo.io.ingest.oxford import plan_traversal
from deeplo.io.store import open_group, open_store
from deeplo.io.submaps import T_VEHICLE_ROBOT, SubmapParams, assemble_submap, iter_submaps
from deeplo.maps.projection import project
from deeplo.maps.scan import scan_maps
from deeplo.synth import robotcar as synth
from deeplo.synth.trajectory import SENSOR_HEIGHT
from pipelines.cli import main
from tests.helpers import REPO_CATALOG, changed_catalog

SHIPPED_EXTRINSICS = Path(deeplo.__file__).parent / "resources" / "robotcar_extrinsics"
NAME = "2014-05-14-13-50-20"
ARRAYS = ("vertex", "normal", "pose", "timestamp", "source_index", "done")


def make_catalog(folder: Path, seed: int = 0) -> Path:
    """The repository catalog with 20 m submaps and 8-submap blocks, so that the stage runs are short."""

    def shorten(data: dict) -> None:
        data["oxford"]["submaps"].update(half_length=10, seed=seed)
        data["oxford"]["store"]["frames_per_block"] = 8

    return changed_catalog(shorten, folder, f"catalog-{seed}.yaml")


def build(catalog: Path, root: Path, store: Path, *extra: str):
    args = [
        "--catalog",
        str(catalog),
        "build-oxford-submaps",
        "--root",
        str(root),
        "--sequences",
        NAME,
        "--out",
        str(store),
        *extra,
    ]
    return CliRunner().invoke(main, args, catch_exceptions=False)


def tree_digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def read_group(store: Path) -> dict[str, np.ndarray]:
    target = open_group(str(store), NAME)
    return {name: target[name][:] for name in ARRAYS}


def planned(root: Path, catalog: Path, **changes):
    section = load_catalog(catalog)["oxford"]
    params = SubmapParams(**{**section["submaps"], **changes})
    return plan_traversal(root, NAME, "lms_front", None, params, section["ins"])


@pytest.fixture(scope="module")
def generated(tmp_path_factory) -> synth.SyntheticTraversal:
    return synth.write_robotcar_traversal(tmp_path_factory.mktemp("robotcar"), NAME, seed=5, length_m=120.0)


@pytest.fixture(scope="module")
def root(generated) -> Path:
    return generated.path.parent


@pytest.fixture(scope="module")
def catalog(tmp_path_factory) -> Path:
    return make_catalog(tmp_path_factory.mktemp("catalog"))


@pytest.fixture(scope="module")
def one_worker(root, catalog, tmp_path_factory) -> tuple[Path, str]:
    store = tmp_path_factory.mktemp("store") / "oxford.zarr"
    result = build(catalog, root, store, "--dask-workers", "1")
    assert result.exit_code == 0, result.output
    return store, result.output


# ------------------------------------------------------------------------------- the generator
def test_generated_traversal_is_native_and_deterministic(generated, tmp_path):
    folder = generated.path
    header = (folder / "gps" / "ins.csv").read_text().splitlines()[0].split(",")
    assert tuple(header) == robotcar.INS_COLUMNS
    ins = robotcar.read_ins(folder / "gps" / "ins.csv")
    scan_times = robotcar.read_timestamps(folder / "lms_front.timestamps")
    assert set(np.diff(ins.timestamps)) == {20_000} and set(ins.status) == {"INS_SOLUTION_GOOD"}  # 50 Hz
    assert np.all((np.diff(scan_times) > 15_000) & (np.diff(scan_times) < 25_000))  # 50 Hz, between INS rows
    assert ins.timestamps[0] < scan_times[0] and scan_times[-1] < ins.timestamps[-1]
    assert scan_times[0] // 1_000_000 == 1_400_075_420  # the traversal's name as UNIX time
    points, reflectance = robotcar.read_scan(folder / "lms_front" / f"{scan_times[len(scan_times) // 2]}.bin")
    assert 200 < len(points) <= 541 and np.all(points[:, 2] == 0) and np.all(reflectance >= 0)
    assert np.all(np.linalg.norm(points, axis=1) < synth.MAX_RANGE)
    # the INS is the truth plus noise: millimetres of jitter, centimetres of drift
    T_world_ins = generated.poses @ T_VEHICLE_ROBOT @ robotcar.load_extrinsics("ins")
    truth = PoseInterpolator(scan_times, T_world_ins)(ins.timestamps[1:-1]).poses[:, :3, 3]
    error = np.linalg.norm(ins.xyz[1:-1] - truth, axis=1)
    assert 1e-3 < np.median(error) and error.max() < 0.3

    # stereo VO at the camera's own ~16 Hz, chained rows, drifting by a few per cent of the distance
    vo = robotcar.read_vo(folder / "vo" / "vo.csv")
    assert np.all((np.diff(vo.source) > 61_000) & (np.diff(vo.source) < 64_000))
    np.testing.assert_array_equal(vo.destination[1:], vo.source[:-1])
    assert ins.timestamps[0] < vo.destination[0] and vo.source[-1] < ins.timestamps[-1]
    times, chained = vo.chain()
    truth = PoseInterpolator(scan_times, generated.poses)(times)  # within the scans' times
    stereo, chained = truth.poses @ T_VEHICLE_ROBOT, chained[truth.valid]  # the truth in the vehicle frame
    stereo, chained = invert(stereo[0]) @ stereo, invert(chained[0]) @ chained
    drift = np.linalg.norm(chained[:, :3, 3] - stereo[:, :3, 3], axis=1)
    assert 0.1 < drift[-1] < 0.05 * np.linalg.norm(np.diff(stereo[:, :3, 3], axis=0), axis=1).sum()

    again = synth.write_robotcar_traversal(tmp_path / "same", NAME, seed=5, length_m=120.0)
    assert tree_digest(again.path) == tree_digest(folder)
    other = synth.write_robotcar_traversal(tmp_path / "other", NAME, seed=6, length_m=120.0)
    assert (other.path / "gps/ins.csv").read_bytes() != (folder / "gps/ins.csv").read_bytes()


def test_make_sample_writes_a_held_out_traversal_with_its_own_seed(tmp_path):
    def make(out: Path, *extra: str):
        args = [
            "make-sample",
            "--out",
            str(out),
            "--frames",
            "2",
            "--held-out-frames",
            "0",
            "--robotcar-length",
            "30",
            *extra,
        ]
        return CliRunner().invoke(main, args, catch_exceptions=False)

    assert make(tmp_path / "a").exit_code == 0
    first, held_out = (tmp_path / "a" / "robotcar" / name for name in (NAME, "2014-06-25-16-22-15"))
    for folder in (first, held_out):
        assert (
            len(robotcar.read_vo(folder / "vo" / "vo.csv")) > 20
            and len(robotcar.read_ins(folder / "gps" / "ins.csv")) > 100
        )
    assert (
        robotcar.read_ins(held_out / "gps" / "ins.csv").xyz[-1, 0]
        != robotcar.read_ins(first / "gps" / "ins.csv").xyz[-1, 0]
    )
    assert make(tmp_path / "b", "--held-out-robotcar-length", "0").exit_code == 0
    assert not (tmp_path / "b" / "robotcar" / "2014-06-25-16-22-15").exists()


# ----------------------------------------------------------------------------------- geometry
def test_road_accumulated_over_80_m_is_planar_and_below_a_z_up_robot(root, catalog):
    traversal = planned(root, catalog, half_length=40.0)
    plan = traversal.plan
    assert len(plan) >= 10

    def downward_beams(index: int) -> np.ndarray:  # within 40 deg of straight down: the road just below the laser
        points = traversal.loader(index)
        return points[np.abs(np.arctan2(points[:, 1], points[:, 0])) < np.radians(40.0)]

    road = assemble_submap(plan, len(plan) // 2, downward_beams).points.astype(np.float64)
    assert np.linalg.norm(np.ptp(road[:, :2], axis=0)) > 70.0 and len(road) > 20_000  # 80 m of road, with turns
    centred = road - road.mean(axis=0)
    _, singular, axes = np.linalg.svd(centred, full_matrices=False)
    assert singular[-1] / np.sqrt(len(road)) < 1.5 * synth.RANGE_NOISE  # plane-fit residual (rms)
    assert abs(axes[-1][2]) > np.cos(np.radians(2.0))  # the road's normal is the robot's z axis ...
    assert road[:, 2].mean() == pytest.approx(-SENSOR_HEIGHT, abs=0.1)  # ... and the road below it

    whole = assemble_submap(plan, len(plan) // 2, traversal.loader)
    layout = catalog_layout(load_catalog(REPO_CATALOG)["oxford"])
    assert project(whole.points, layout.projection)[1].share_inside > 0.93  # the catalog's FOV keeps most


def test_centre_pose_is_the_interpolated_pose_of_the_centre_scan(generated, root, one_worker):
    stored = read_group(one_worker[0])
    folder = root / NAME
    ins = robotcar.read_ins(folder / "gps" / "ins.csv")
    scan_times = robotcar.read_timestamps(folder / "lms_front.timestamps")
    centre_times = scan_times[stored["source_index"]]
    np.testing.assert_allclose(stored["timestamp"] * 1e6, centre_times, rtol=0, atol=1.0)
    interpolated = PoseInterpolator(ins.timestamps, ins.poses(), ins.status)(centre_times)
    assert interpolated.valid.all()
    expected = interpolated.poses @ invert(robotcar.load_extrinsics("ins")) @ T_VEHICLE_ROBOT
    np.testing.assert_allclose(stored["pose"], expected, rtol=0, atol=1e-9)
    truth = generated.poses[stored["source_index"]]
    assert np.abs(stored["pose"][:, :3, 3] - truth[:, :3, 3]).max() < 0.3  # INS noise
    relative = np.swapaxes(stored["pose"][:, :3, :3], 1, 2) @ truth[:, :3, :3]
    assert np.degrees(Rotation.from_matrix(relative).magnitude()).max() < 0.3
    np.testing.assert_allclose(stored["pose"][:, :3, 2], np.tile([0, 0, -1], (len(truth), 1)), atol=0.05)  # z up


# ---------------------------------------------------------------------------------- the stage
def test_stage_writes_submaps_times_indices_and_attributes(root, catalog, one_worker):
    store, output = one_worker
    traversal = planned(root, catalog)
    plan = traversal.plan
    stored = read_group(store)
    assert stored["vertex"].shape == (len(plan), 3, 64, 720) and stored["done"].all()
    np.testing.assert_array_equal(stored["source_index"], plan.centre_scan)
    attrs = open_group(str(store), NAME).attrs
    assert attrs["dataset"] == "oxford" and attrs["sensor"] == "lms_front" and "z up" in attrs["frame"]
    assert attrs["traversal_type"] == "Alternate"  # the catalog's types
    assert attrs["submaps"]["half_length"] == 10 and attrs["ins"]["max_gap_us"] == 100_000
    assert attrs["projection"]["height"] == 64 and attrs["frames_per_block"] == 8
    np.testing.assert_array_equal(attrs["extrinsics"]["T_vehicle_laser"], robotcar.load_extrinsics("lms_front"))
    # the stored maps are the library's, up to the quantised codec
    layout = catalog_layout(load_catalog(catalog)["oxford"])
    k = len(plan) // 3
    *_, submap = iter_submaps(plan, traversal.loader, k - k % 8, k + 1)  # assembled as in its block
    vertex, normal = scan_maps(submap.points, layout.projection, layout.normals)
    assert np.abs(stored["vertex"][k] - vertex).max() <= layout.codec.vertex_step / 2 + 1e-6
    assert ((np.abs(stored["normal"][k]).sum(axis=0) > 0) == (np.abs(normal).sum(axis=0) > 0)).all()
    # summary: submaps, scans used and dropped, rate, bytes per submap, share inside the FOV
    dropped = plan.dropped
    summary = re.search(rf"{NAME}: \d+ submaps in .*", output).group(0)  # (after the progress bar's last \r)
    assert f"{len(plan)} submaps in " in summary and "submaps/s" in summary and "MB/submap" in summary
    assert (
        f"{len(plan.scan_times)} scans: {plan.scan_used.sum()} used, {sum(dropped.values())} dropped" in summary
        and f"{dropped['at_rest']} at rest" in summary
        and dropped["at_rest"] > 0
    )  # the creeping start
    share = float(re.search(r"([\d.]+)% of points inside the FOV", summary).group(1))
    assert 70.0 < share <= 100.0  # 20 m submaps: more points close below the car than at 80 m


def test_two_workers_write_the_same_store_as_one(root, catalog, one_worker, tmp_path):
    store = tmp_path / "two.zarr"
    assert build(catalog, root, store, "--dask-workers", "2").exit_code == 0
    one, two = read_group(one_worker[0]), read_group(store)
    for name in ARRAYS:
        np.testing.assert_array_equal(one[name], two[name], err_msg=name)


def test_interrupted_run_resumes_and_a_finished_one_rewrites_nothing(root, catalog, one_worker, tmp_path):
    store = tmp_path / "resumed.zarr"
    shutil.copytree(one_worker[0], store)
    target = open_store(str(store), mode="r+", consolidated=False)[NAME]
    n = target["done"].shape[0]
    # as if killed after the first two blocks: later blocks missing or half written
    target["done"][16:] = False
    target["vertex"][16:24] = 0.0
    target["normal"][24:] = 0.0
    result = build(catalog, root, store, "--dask-workers", "1")
    assert result.exit_code == 0, result.output
    assert f"{n - 16} to do" in result.output
    expected, resumed = read_group(one_worker[0]), read_group(store)
    for name in ARRAYS:
        np.testing.assert_array_equal(resumed[name], expected[name], err_msg=name)
    before = {p: p.stat().st_mtime_ns for p in store.rglob("*") if p.is_file() and "c" in p.parts}
    result = build(catalog, root, store, "--dask-workers", "1")
    assert "already done, nothing rewritten" in result.output
    assert before == {p: p.stat().st_mtime_ns for p in before}


def test_other_submap_parameters_are_refused_unless_overwrite(root, catalog, one_worker, tmp_path):
    store = tmp_path / "mismatch.zarr"
    shutil.copytree(one_worker[0], store)
    before = tree_digest(store)
    extrinsics = tmp_path / "extrinsics"
    shutil.copytree(SHIPPED_EXTRINSICS, extrinsics)
    values = (extrinsics / "lms_front.txt").read_text().split()
    (extrinsics / "lms_front.txt").write_text(
        " ".join([values[0], values[1], str(float(values[2]) + 0.01), *values[3:]])
    )
    result = build(
        catalog, root, store, "--dask-workers", "1", "--extrinsics", str(extrinsics)
    )  # same submaps, moved laser
    assert result.exit_code != 0 and "different extrinsics" in result.output and "--overwrite" in result.output
    reseeded = make_catalog(tmp_path, seed=1)  # other submap centres
    result = build(reseeded, root, store, "--dask-workers", "1")
    assert result.exit_code != 0 and "--overwrite" in result.output
    assert tree_digest(store) == before
    assert build(reseeded, root, store, "--dask-workers", "1", "--overwrite").exit_code == 0
    assert open_group(str(store), NAME).attrs["submaps"]["seed"] == 1


def test_changed_inputs_are_refused_and_a_damaged_chunk_is_rewritten(root, catalog, one_worker, tmp_path):
    store = tmp_path / "changed.zarr"
    shutil.copytree(one_worker[0], store)
    before = tree_digest(store)
    scan = next((root / NAME / "lms_front").glob("*.bin"))
    stat = scan.stat()
    os.utime(scan, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))  # the scan replaced (same size)
    try:
        result = build(catalog, root, store, "--dask-workers", "1")
    finally:
        os.utime(scan, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert result.exit_code == 1 and result.output.strip().splitlines()[-1] == (
        f"Error: {store}/{NAME}: inputs changed since the group was built: lms_front (scan sizes or modification "
        "times); "
        "rerun with --overwrite to rebuild it"
    )
    (store / NAME / "normal" / "c" / "3" / "0" / "0" / "0").unlink()
    result = build(catalog, root, store, "--dask-workers", "1")
    assert result.exit_code == 0 and "frame 3 normal: chunk missing; rewriting their blocks" in result.output
    assert tree_digest(store) == before


def truncate_scan(folder: Path) -> Path:
    path = sorted((folder / "lms_front").glob("*.bin"))[40]
    path.write_bytes(path.read_bytes()[:-5])
    return path


def remove_scan(folder: Path) -> Path:
    path = sorted((folder / "lms_front").glob("*.bin"))[40]
    path.unlink()
    return path


def _edit_line(path: Path, number: int, edit) -> Path:
    lines = path.read_text().splitlines()
    lines[number - 1] = edit(lines[number - 1])
    path.write_text("\n".join(lines) + "\n")
    return path


def malformed_ins_row(folder: Path) -> Path:
    return _edit_line(folder / "gps/ins.csv", 30, lambda line: line.replace(",", ",x", 6))


def short_ins_row(folder: Path) -> Path:
    return _edit_line(folder / "gps/ins.csv", 30, lambda line: ",".join(line.split(",")[:9]))


def missing_ins_column(folder: Path) -> Path:
    return _edit_line(folder / "gps/ins.csv", 1, lambda line: line.replace(",yaw", ",heading"))


def scan_times_out_of_order(folder: Path) -> Path:
    path = folder / "lms_front.timestamps"
    lines = path.read_text().splitlines()
    lines[10], lines[11] = lines[11], lines[10]
    path.write_text("\n".join(lines) + "\n")
    return path


def short_ins(folder: Path) -> Path:
    path = folder / "gps/ins.csv"
    path.write_text("\n".join(path.read_text().splitlines()[:200]) + "\n")  # 4 s: too short for a submap
    return path


def missing_traversal(folder: Path) -> Path:
    shutil.rmtree(folder)
    return folder


@pytest.mark.parametrize(
    ("corrupt", "problem"),
    [
        (truncate_scan, "not a multiple of 24"),
        (remove_scan, "scan listed in"),
        (malformed_ins_row, ":30: "),
        (short_ins_row, ":30: expected 15 fields"),
        (missing_ins_column, ":1: missing column(s) yaw"),
        (scan_times_out_of_order, ":12: timestamp"),
        (short_ins, "too short for one 20 m submap"),
        (missing_traversal, "traversal folder not found"),
    ],
)
def test_bad_input_is_one_clear_error_and_the_store_is_untouched(corrupt, problem, root, catalog, one_worker, tmp_path):
    copy = tmp_path / "robotcar"
    shutil.copytree(root, copy)
    culprit = corrupt(copy / NAME)
    store = tmp_path / "kept.zarr"
    shutil.copytree(one_worker[0], store)
    before = tree_digest(store)
    result = build(catalog, copy, store, "--dask-workers", "1", "--overwrite")
    assert result.exit_code != 0
    message = result.output.strip().splitlines()[-1]
    assert str(culprit) in message and problem in message, message
    assert tree_digest(store) == before


def test_missing_extrinsics_are_named(root, catalog, tmp_path):
    (tmp_path / "extrinsics").mkdir()
    shutil.copy(SHIPPED_EXTRINSICS / "ins.txt", tmp_path / "extrinsics")
    result = build(catalog, root, tmp_path / "s.zarr", "--extrinsics", str(tmp_path / "extrinsics"))
    assert result.exit_code != 0 and str(tmp_path / "extrinsics" / "lms_front.txt") in result.output
    assert not (tmp_path / "s.zarr").exists()


def test_scans_without_a_valid_ins_pose_are_dropped_and_counted(root, catalog, tmp_path):
    copy = tmp_path / "robotcar"
    shutil.copytree(root, copy)
    path = copy / NAME / "gps/ins.csv"
    lines = path.read_text().splitlines()
    lines[300:303] = [line.replace("INS_SOLUTION_GOOD", "INS_BAD_GPS_AGREEMENT") for line in lines[300:303]]
    del lines[500:510]  # a 220 ms gap
    path.write_text("\n".join(lines[:1] + lines[60:]) + "\n")  # and the INS starts 1.2 s after the scans
    dropped = planned(copy, catalog).plan.dropped
    assert dropped["outside_ins"] == 59 and dropped["ins_gap"] == 11 and dropped["bad_ins_status"] == 4


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d["oxford"].update(extrinsics=3), "oxford.extrinsics must be str or null"),
        (lambda d: d["oxford"].pop("traversals"), "missing key 'oxford.traversals'"),
        (lambda d: d["oxford"]["submaps"].update(spacing_min=2.5), "invalid submap parameters"),
        (
            lambda d: d["oxford"]["ins"].update(good_statuses="INS_SOLUTION_GOOD"),
            "oxford.ins.good_statuses must be a list",
        ),
        (
            lambda d: d["oxford"]["splits"].update(test=["2020-01-01-00-00-00"]),
            "unknown entries ['2020-01-01-00-00-00']",
        ),
        (lambda d: d["oxford"]["types"].update({"2020-01-01-00-00-00": "Long"}), "oxford.types names unknown entries"),
        (lambda d: d["oxford"]["types"].update({NAME: 3}), f"oxford.types.{NAME} must be str"),
        (lambda d: d["oxford"].pop("types"), "missing key 'oxford.types'"),
    ],
)
def test_oxford_catalog_section_is_validated(change, message, tmp_path):
    path = changed_catalog(change, tmp_path)
    with pytest.raises(CatalogError, match="bad.yaml") as error:
        load_catalog(path)
    assert message in str(error.value)


def test_a_catalog_without_oxford_section_still_serves_kitti(root, tmp_path):
    path = changed_catalog(lambda data: data.pop("oxford"), tmp_path, "kitti-only.yaml")
    assert "kitti" in load_catalog(path) and "oxford" not in load_catalog(path)
    result = build(path, root, tmp_path / "s.zarr")
    assert result.exit_code != 0 and "no oxford section" in result.output


# ------------------------------------------------------------------------------ the StereoVO baseline
def test_stereo_vo_baseline_end_to_end(generated, catalog, one_worker, tmp_path):
    store = one_worker[0]

    def run(*args):
        return CliRunner().invoke(main, ["--catalog", str(catalog), *map(str, args)], catch_exceptions=False)

    result = run("infer", "--baseline", "stereo-vo", "--data", store, "--sequences", NAME, "--out", tmp_path / "vo")
    assert result.exit_code == 0, result.output
    # the VO in the submaps' robot frame, at the submap times: the truth up to the VO's drift
    group = group_poses(str(store), NAME)
    poses = np.load(tmp_path / "vo" / f"{NAME}.npy")
    truth = generated.poses[group.source_index]
    truth = invert(truth[0]) @ truth
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)
    travelled = np.linalg.norm(np.diff(truth[:, :3, 3], axis=0), axis=1).sum()
    error = np.linalg.norm(poses[:, :3, 3] - truth[:, :3, 3], axis=1)
    assert truth[-1, 0, 3] > 20.0 and abs(truth[-1, 1, 3]) > 5.0  # forward and turning: a frame error would show
    assert 0.01 < error.max() < 0.05 * travelled
    heading = np.degrees(Rotation.from_matrix(np.swapaxes(poses[:, :3, :3], 1, 2) @ truth[:, :3, :3]).magnitude())
    assert heading.max() < 1.0

    result = run(
        "evaluate",
        "--protocol",
        "oxford",
        "--pred",
        tmp_path / "vo",
        "--method",
        "StereoVO",
        "--data",
        store,
        "--sequences",
        NAME,
        "--out",
        tmp_path / "eval",
    )
    assert result.exit_code == 0, result.output
    numbers = json.loads((tmp_path / "eval" / "metrics.json").read_text())["traversals"][NAME]
    vo = numbers["methods"]["StereoVO"]
    assert numbers["type"] == "Alternate" and vo["num_matched_poses"] == len(group)
    assert 0.01 < vo["absolute_errors"]["trans_m"]["rmse"] < 0.03 * travelled
    for errors in vo["relative_errors"].values():
        assert errors["trans_perc"]["num_samples"] > 10
        assert 0.0 < errors["trans_perc"]["median"] < 5.0 and errors["yaw"]["median"] < 1.0
    assert (
        f"| {NAME} | Alternate | {vo['absolute_errors']['trans_m']['rmse']:.2f} |"
        in (tmp_path / "eval" / "table.md").read_text()
    )

    # --raw-root reads another copy; a bad row there is one line naming file and line
    copy = tmp_path / "raw" / NAME / "vo"
    copy.mkdir(parents=True)
    lines = (generated.path / "vo" / "vo.csv").read_text().splitlines()
    lines[4] = lines[4].replace(",", ",,", 1)
    (copy / "vo.csv").write_text("\n".join(lines) + "\n")
    result = CliRunner().invoke(
        main,
        [
            "infer",
            "--baseline",
            "stereo-vo",
            "--data",
            str(store),
            "--sequences",
            NAME,
            "--out",
            str(tmp_path / "x"),
            "--root",
            str(tmp_path / "raw"),
        ],
    )
    assert result.exit_code == 1 and result.output == f"Error: {copy / 'vo.csv'}:5: expected 8 fields, got 9\n"
