"""`pipe build-oxford-submaps` end to end on generated RobotCar-format data: what it writes, with one
worker or two, resumed, and rebuilt only when asked."""

from __future__ import annotations

import os
import re
import shutil

import numpy as np

from deeplo.io.catalog import layout as catalog_layout, load_catalog
from deeplo.io.formats import robotcar
from deeplo.io.store import open_group, open_store
from deeplo.io.submaps import iter_submaps
from deeplo.maps.scan import scan_maps
from tests.helpers import tree_digest
from tests.helpers.robotcar import ARRAYS, NAME, SHIPPED_EXTRINSICS, build, make_catalog, planned, read_group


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
