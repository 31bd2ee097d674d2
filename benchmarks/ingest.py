"""Ingest benchmark on real KITTI scans: per-stage ms per scan next to plain numpy, codecs, end-to-end scans/s.

    python benchmarks/ingest.py [--scans 200,2000] [--workers 1,2] [--compare ../main] [--shared-data ../shared/data]

The real scans of ../shared/data (KITTI 00, scans 0-5 and 11-60) are repeated (hard links) into a
temporary sequence. End to end is `pipe ingest-kitti` as a user runs it (a fresh process and local
cluster each time); the marginal rate ``(N2 - N1) / (T2 - T1)`` of a short and a long run leaves
cluster start-up out (each the fastest of ``--repeat`` rounds, which interleave the worker counts: other
load only slows a run, and the machine's drift falls on every setting alike); the same
blocks then run in one and two plain processes without Dask, what the cores give, and a pure-arithmetic
and a memory-streaming loop in one and two processes, what this machine gives. ``--compare
CHECKOUT`` runs the same measurements with another checkout's code (e.g. main, the before)
interleaved with this one's, in the same run. The load average is printed
with each figure: on a shared machine, figures taken under load are slower.
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
REAL = ("kitti-odometry-seq00-frames000000-000005", "kitti-odometry-seq00-frames000011-000060")


def load() -> str:
    return f"load {os.getloadavg()[0]:.1f}"


def repeated_sequence(shared: Path, target: Path, scans: int) -> Path:
    """A KITTI root whose sequence 00 repeats the real scans to ``scans`` scans."""
    real = sorted(p for name in REAL for p in (shared / name / "sequences/00/velodyne").glob("*.bin"))
    velodyne = target / "sequences/00/velodyne"
    velodyne.mkdir(parents=True)
    for i in range(scans):
        os.link(real[i % len(real)], velodyne / f"{i:06d}.bin")
    source = shared / REAL[0]
    for name in ("calib.txt", "times.txt"):
        shutil.copy(source / "sequences/00" / name, target / "sequences/00" / name)
    times = target / "sequences/00/times.txt"
    times.write_text("".join(f"{0.1 * i:.6e}\n" for i in range(scans)))
    (target / "poses").mkdir()
    poses = (source / "poses/00.txt").read_text().splitlines()
    (target / "poses/00.txt").write_text("\n".join(poses[i % len(poses)] for i in range(scans)) + "\n")
    return target


# --- plain numpy: the same steps, the baseline of the kernels -------------------------------------


def numpy_project(points: np.ndarray, params) -> np.ndarray:
    """Eq. 1 in numpy: pixels, then the nearest point of each pixel (sort by pixel and range)."""
    xyz = points[:, :3].astype(np.float64)
    squared = (xyz**2).sum(axis=1)
    u = (params.fov_h / 2 - np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0]))) / params.res_h
    v = (params.fov_up - np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))) / params.res_v
    rows, columns = np.floor(v).astype(np.int64), np.floor(u).astype(np.int64) % params.width
    keep = (squared > 0) & (rows >= 0) & (rows < params.height)
    pixel, squared, xyz = (rows * params.width + columns)[keep], squared[keep], xyz[keep]
    order = np.lexsort((squared, pixel))
    first = order[np.r_[True, pixel[order][1:] != pixel[order][:-1]]]
    vertex = np.zeros((3, params.height * params.width), np.float32)
    vertex[:, pixel[first]] = xyz[first].T
    return vertex.reshape(3, params.height, params.width)


def numpy_normals(vertex: np.ndarray, params) -> np.ndarray:
    """The NICP window normals in numpy: shifted images for the sums, batched ``eigh``."""
    ranges = np.linalg.norm(vertex, axis=0)
    height, width = ranges.shape
    sums = np.zeros((10, height, width))
    for dr in range(-(params.window_rows // 2), params.window_rows // 2 + 1):
        for dc in range(-(params.window_cols // 2), params.window_cols // 2 + 1):
            shifted = np.roll(np.concatenate([vertex, ranges[None]]), (-dr, -dc), axis=(1, 2))
            if dr > 0:
                shifted[:, height - dr :] = 0
            elif dr < 0:
                shifted[:, :-dr] = 0
            use = (shifted[3] > 0) & (np.abs(shifted[3] - ranges) <= params.range_gate)
            d = np.where(use, shifted[:3] - vertex, 0.0)
            sums += np.concatenate(
                [use[None], d, [d[i] * d[j] for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))]]
            )
    valid = (ranges > 0) & (sums[0] >= params.min_neighbours)
    s = sums[:, valid]
    mean = s[1:4] / s[0]
    c = s[4:] / s[0] - np.stack([mean[i] * mean[j] for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))])
    covariance = np.stack([c[[0, 1, 2]], c[[1, 3, 4]], c[[2, 4, 5]]]).transpose(2, 0, 1)
    normals = np.linalg.eigh(covariance)[1][:, :, 0]
    normals *= -np.sign((normals * vertex[:, valid].T).sum(axis=1, keepdims=True) + 1e-30)
    normal = np.zeros_like(vertex)
    normal[:, valid] = normals.T
    return normal


def per_stage(root: Path, work: Path, frames: int = 64) -> dict[str, float]:
    """CPU milliseconds per scan of read, projection, normals and write in this process, and plain numpy's.

    CPU time, not wall time: on a shared machine it is what a core of one's own would take (the write
    counts every thread of the process, zarr encodes on its own threads).
    """
    from deeplo.io import store
    from deeplo.io.catalog import layout as catalog_layout, load_catalog
    from deeplo.io.formats import kitti
    from deeplo.io.store import FrameTable
    from deeplo.maps.normals import compute_normals
    from deeplo.maps.projection import project

    layout = catalog_layout(
        load_catalog(Path(store.__file__).parents[2] / "data_catalog.yaml")["kitti"]
    )  # the code's own
    sequence = kitti.open_sequence(root, "00")
    n = layout.frames_per_block * max(1, frames // layout.frames_per_block)
    url = str(work / f"stages-{os.getpid()}.zarr")
    table = FrameTable(sequence.poses_velo[:n], sequence.timestamps[:n], sequence.scan_indices[:n])
    store.prepare_group(url, "00", layout, table, {"dataset": "kitti"}, overwrite=True)
    shape = (n, 3, layout.projection.height, layout.projection.width)
    maps = {"vertex": np.empty(shape, np.float32), "normal": np.empty(shape, np.float32)}
    warm = kitti.read_scan(sequence.scan_paths[0]).points
    compute_normals(project(warm, layout.projection)[0], layout.normals)  # compile or load the kernels once
    timings = dict.fromkeys(("read", "projection", "normals", "write", "numpy projection", "numpy normals"), 0.0)
    for i, path in enumerate(sequence.scan_paths[:n]):
        t0 = time.thread_time()
        points = kitti.read_scan(path).points
        t1 = time.thread_time()
        maps["vertex"][i] = project(points, layout.projection)[0]
        t2 = time.thread_time()
        maps["normal"][i] = compute_normals(maps["vertex"][i], layout.normals)
        t3 = time.thread_time()
        timings["read"] += t1 - t0
        timings["projection"] += t2 - t1
        timings["normals"] += t3 - t2
        if i < 8:  # plain numpy is slow: a few scans
            t4 = time.thread_time()
            vertex = numpy_project(points, layout.projection)
            t5 = time.thread_time()
            numpy_normals(vertex, layout.normals)
            timings["numpy projection"] += (t5 - t4) * n / 8
            timings["numpy normals"] += (time.thread_time() - t5) * n / 8
    t0 = time.process_time()
    with getattr(store, "fast_codecs", contextlib.nullcontext)():  # as the ingest's workers write (where it exists)
        for start in range(0, n, layout.frames_per_block):
            stop = start + layout.frames_per_block
            store.write_block(url, "00", start, {k: v[start:stop] for k, v in maps.items()})
    timings["write"] = time.process_time() - t0
    return {k: 1e3 * v / n for k, v in timings.items()}


def print_stages(root: Path, work: Path) -> None:
    s = per_stage(root, work)
    ours = sum(s[k] for k in ("read", "projection", "normals", "write"))
    plain = s["read"] + s["numpy projection"] + s["numpy normals"] + s["write"]
    print(
        f"  CPU per scan (ms): read {s['read']:.2f}, projection {s['projection']:.2f}, normals {s['normals']:.2f}, "
        f"write {s['write']:.2f}; sum {ours:.2f} = {1e3 / ours:.0f} scans/s on one core ({load()})"
    )
    print(
        f"  plain numpy: projection {s['numpy projection']:.2f}, normals {s['numpy normals']:.2f}; "
        f"sum {plain:.2f} = {1e3 / plain:.1f} scans/s: the kernels are {plain / ours:.0f}x that"
    )


def codec_table(root: Path, work: Path, frames: int = 32) -> None:
    """MB per frame, worst vertex and normal error and read time of each encoding."""
    from deeplo.io import store
    from deeplo.io.catalog import layout as catalog_layout, load_catalog
    from deeplo.io.formats import kitti
    from deeplo.io.store import FrameTable
    from deeplo.maps.scan import scan_maps_with_stats

    layout = catalog_layout(load_catalog(REPO / "data_catalog.yaml")["kitti"])
    sequence = kitti.open_sequence(root, "00")
    table = FrameTable(sequence.poses_velo[:frames], sequence.timestamps[:frames], sequence.scan_indices[:frames])
    shape = (frames, 3, layout.projection.height, layout.projection.width)
    maps = {"vertex": np.empty(shape, np.float32), "normal": np.empty(shape, np.float32)}
    for i, path in enumerate(sequence.scan_paths[:frames]):
        maps["vertex"][i], maps["normal"][i], _ = scan_maps_with_stats(
            kitti.read_scan(path).points, layout.projection, layout.normals
        )
    options = {
        "lossless float32, zstd-3": store.MapCodec(name="lossless", compressor="zstd", level=3),
        "lossless float32, lz4": store.MapCodec(name="lossless", compressor="lz4", level=5),
        "quantized, zstd-3": replace(layout.codec, compressor="zstd", level=3),
        "quantized, lz4": replace(layout.codec, compressor="lz4", level=5),
    }
    for label, codec in options.items():
        url = str(work / f"codec-{label.replace(' ', '').replace(',', '-')}.zarr")
        store.prepare_group(url, "00", replace(layout, codec=codec, frames_per_block=frames), table, {}, overwrite=True)
        store.write_block(url, "00", 0, maps)
        group = store.open_store(url, consolidated=False)["00"]
        error_mm = 1e3 * float(np.abs(group["vertex"][:] - maps["vertex"]).max())
        stored, exact = (np.moveaxis(a, 1, -1).astype(np.float64) for a in (group["normal"][:], maps["normal"]))
        has = np.abs(exact).sum(axis=-1) > 0
        cross, dot = np.linalg.norm(np.cross(stored, exact), axis=-1), (stored * exact).sum(axis=-1)
        angle = float(np.degrees(np.arctan2(cross, dot))[has].max())
        t0 = time.perf_counter()
        for i in range(frames):
            group["vertex"][i], group["normal"][i]
        read_ms = 1e3 * (time.perf_counter() - t0) / frames
        default = " (default)" if codec == layout.codec else ""
        print(
            f"  {label + default:36s} {store.stored_bytes(url, '00') / frames / 1e6:.3f} MB/frame, vertex error "
            f"{error_mm:.2f} mm, normal error {angle:.3f} deg, reads a frame in {read_ms:.2f} ms"
        )


IDLE_CLUSTER = """
import sys, time, psutil
from pipelines.cluster import dask_client

def tree_cpu():
    return sum(sum(p.cpu_times()[:2]) for p in [psutil.Process(), *psutil.Process().children(recursive=True)])

with dask_client(2, None) as client:
    client.submit(sum, [1]).result()
    time.sleep(2)
    cpu, started = tree_cpu(), time.perf_counter()
    time.sleep(float(sys.argv[1]))
    print(1e3 * (tree_cpu() - cpu) / (time.perf_counter() - started))
"""


def idle_cluster_cpu(code: Path, seconds: float = 15) -> float:
    """CPU milliseconds a second that ``code``'s local cluster of 2 workers (`pipelines.cluster.dask_client`) takes
    while it waits for tasks: the periodic work that a slower run pays more of per scan."""
    result = subprocess.run(
        [sys.executable, "-c", IDLE_CLUSTER, str(seconds)],
        cwd=code,
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(code)},
        check=True,
    )
    return float(result.stdout.strip().splitlines()[-1])


ROLES = ("client, scheduler and nannies", "workers", "other")


def ingest_seconds(code: Path, root: Path, url: str, workers: int) -> tuple[float, float, dict[str, float]]:
    """Wall and CPU seconds of `pipe ingest-kitti` in a fresh process running ``code``'s checkout: all its processes
    (exact, from the kernel's accounting of waited-for children) and by `ROLES` (sampled every 50 ms)."""
    import psutil  # a requirement of distributed

    shutil.rmtree(url, ignore_errors=True)  # a fresh store: rebuilding one deletes its chunks first, O(N) on one core
    command = [
        sys.executable,
        "-m",
        "pipelines.cli",
        "ingest-kitti",
        "--root",
        str(root),
        "--sequences",
        "00",
        "--out",
        url,
        "--workers",
        str(workers),
    ]
    started, used = time.perf_counter(), _children_cpu()
    process = subprocess.Popen(
        command,
        cwd=code,
        env={**os.environ, "PYTHONPATH": str(code)},
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    sampled: dict[int, tuple[str, float]] = {}
    with contextlib.suppress(psutil.Error):
        main = psutil.Process(process.pid)
        while process.poll() is None:
            for member in [main, *main.children(recursive=True)]:
                with contextlib.suppress(psutil.Error):
                    times = member.cpu_times()
                    role = sampled[member.pid][0] if member.pid in sampled else _role(member, process.pid)
                    sampled[member.pid] = role, times.user + times.system
            time.sleep(0.05)
    stdout, stderr = process.communicate()
    seconds, cpu = time.perf_counter() - started, _children_cpu() - used
    if process.returncode or not re.search(r"frames/s", stdout):
        raise RuntimeError(stdout + stderr)
    roles = dict.fromkeys(ROLES, 0.0)
    for role, seconds_used in sampled.values():
        roles[role] += seconds_used
    return seconds, cpu, roles


def _role(process, main: int) -> str:
    """Which of `ROLES` a process of the ingest's tree is: the nannies run in the `pipe` process, the workers
    are its multiprocessing children (not its resource tracker)."""
    command = " ".join(process.cmdline())
    if process.pid == main:
        return ROLES[0]
    return ROLES[1] if process.ppid() == main and "spawn_main" in command else ROLES[2]


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def plain_processes(root: Path, url: str, processes: int) -> tuple[float, float]:
    """Scans/s and CPU ms a scan of the ingest's block function in ``processes`` plain processes, no Dask: it
    rewrites the full blocks of ``url``, the store `pipe ingest-kitti` wrote from ``root``."""
    from deeplo.io import store

    layout = store.read_layout(store.open_store(url)["00"])
    paths = sorted(str(p) for p in (root / "sequences/00/velodyne").glob("*.bin"))
    block = layout.frames_per_block
    starts = list(range(0, len(paths) - len(paths) % block, block))
    timings = _spawned(_blocks, [(url, paths, layout, starts[i::processes]) for i in range(processes)])
    scans = len(starts) * block
    return scans / max(wall for wall, _ in timings), 1e3 * sum(cpu for _, cpu in timings) / scans


def _spawned(target, arguments: list[tuple]) -> list:
    """What ``target(*args, results)`` puts in ``results``, from one spawned process per ``args``, all at once."""
    context = multiprocessing.get_context("spawn")
    results = context.Queue()
    workers = [context.Process(target=target, args=(*args, results)) for args in arguments]
    for worker in workers:
        worker.start()
    values = [results.get() for _ in workers]
    for worker in workers:
        worker.join()
    return values


def _blocks(url: str, paths: list[str], layout, starts: list[int], results) -> None:
    """`kitti_block` on the blocks at ``starts``, timed after one untimed block (imports, numba's cache)."""
    from deeplo.io.ingest.kitti import kitti_block

    block = layout.frames_per_block

    def write(start: int) -> None:
        kitti_block("00", start, start + block, (url, paths[start : start + block], layout))

    write(starts[0])
    wall, cpu = time.perf_counter(), time.process_time()
    for start in starts:
        write(start)
    results.put((time.perf_counter() - wall, time.process_time() - cpu))


def machine_scaling(seconds: float = 3.0) -> dict[str, float]:
    """What 2 processes give over 1 on this machine, for pure arithmetic and for streaming through memory
    (the ceiling of any workers' scaling here: kernels that move memory share its bandwidth)."""

    def rate(loop, processes: int) -> float:
        return sum(_spawned(loop, [(seconds,)] * processes))

    return {
        loop.__name__.strip("_"): max(rate(loop, 2) for _ in range(2)) / max(rate(loop, 1) for _ in range(2))
        for loop in (_arithmetic, _streaming)
    }


def _arithmetic(seconds: float, results) -> None:
    """Loop iterations a second of a dependent multiply-add chain (registers only)."""
    import numba

    chain = numba.njit(_chain)
    chain(1)
    done, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        chain(10_000_000)
        done += 10_000_000
    results.put(done / (time.perf_counter() - start))


def _chain(n: int) -> float:
    x = 0.0
    for _ in range(n):
        x = x * 0.999999 + 1.0
    return x


def _streaming(seconds: float, results) -> None:
    """Passes a second of a multiply over 32 MB into another 32 MB (beyond the caches)."""
    a = np.ones(8_000_000, np.float32)
    b = np.empty_like(a)
    done, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        np.multiply(a, 1.0001, out=b)
        done += 1
    results.put(done / (time.perf_counter() - start))


def run() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", default="200,2000", help="Scans of the short and the long end-to-end run.")
    parser.add_argument("--workers", default="1,2")
    parser.add_argument(
        "--repeat",
        type=int,
        default=3,
        help="Rounds of every end-to-end run, interleaved; the fastest of each counts (others' load only slows).",
    )
    parser.add_argument("--compare", type=Path, help="Another checkout (e.g. main) measured the same way, interleaved.")
    parser.add_argument("--shared-data", type=Path, default=REPO.parent / "shared" / "data")
    parser.add_argument("--stages-only", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--root", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.stages_only:  # one checkout's in-process figures (run with its PYTHONPATH), in a worker process as
        # the ingest's tasks run (zarrs, when installed, writes only in worker processes: `store.fast_codecs`)
        worker = multiprocessing.get_context("spawn").Process(
            target=print_stages, args=(args.root, Path(tempfile.mkdtemp(dir=args.root.parent)))
        )
        worker.start()
        worker.join()
        return
    if not all((args.shared_data / name).is_dir() for name in REAL):
        raise SystemExit(f"{args.shared_data}: real KITTI frames {', '.join(REAL)} not found (pass --shared-data)")
    short, long = (int(n) for n in args.scans.split(","))
    codes = {"this checkout": REPO} | ({f"{args.compare}": args.compare.resolve()} if args.compare else {})
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        roots = {n: repeated_sequence(args.shared_data, work / f"dataset-{n}", n) for n in (short, long)}
        for label, code in codes.items():
            print(f"in-process stages, {label}:", flush=True)
            subprocess.run(
                [sys.executable, __file__, "--stages-only", "--root", str(roots[short])],
                env={**os.environ, "PYTHONPATH": str(code)},
                check=True,
            )
        if REPO in codes.values():
            sys.path.insert(0, str(REPO))
            print("codecs (this checkout):")
            codec_table(roots[short], work)
        for label, code in codes.items():
            print(
                f"idle local cluster of 2 workers, {label}: {idle_cluster_cpu(code):.1f} ms CPU a second ({load()})",
                flush=True,
            )
        rates: dict[tuple[str, int], float] = {}
        worker_counts = [int(w) for w in args.workers.split(",")]
        runs: dict[tuple[str, int, int], list] = {}
        for _ in range(args.repeat):  # interleaved: the machine's drift over minutes falls on every setting alike
            for workers in worker_counts:
                for label, code in codes.items():
                    for n in (short, long):
                        runs.setdefault((label, workers, n), []).append(
                            ingest_seconds(code, roots[n], str(work / f"e2e-{n}.zarr"), workers)
                        )
        for workers in worker_counts:
            for label in codes:
                (wall_short, cpu_short, roles_short), (wall_long, cpu_long, roles_long) = (
                    min(runs[label, workers, n], key=lambda run: run[0]) for n in (short, long)
                )
                rates[label, workers] = (long - short) / (wall_long - wall_short)
                cpu_ms = 1e3 * (cpu_long - cpu_short) / (long - short)
                split = ", ".join(
                    f"{role} {1e3 * (roles_long[role] - roles_short[role]) / (long - short):.2f}" for role in ROLES
                )
                print(
                    f"end to end, {label}, {workers} worker(s): {short} scans {wall_short:.1f} s, {long} scans "
                    f"{wall_long:.1f} s: marginal {rates[label, workers]:.0f} scans/s (wall, {load()}); CPU "
                    f"{cpu_ms:.2f} ms a scan in all processes ({split}), so {workers * 1e3 / cpu_ms:.0f} scans/s "
                    f"on {workers} idle core(s)",
                    flush=True,
                )
        if REPO in codes.values():  # the same blocks without Dask: what the cores give
            for processes in (1, 2):
                rate, cpu_ms = plain_processes(roots[long], str(work / f"e2e-{long}.zarr"), processes)
                print(
                    f"the block function without Dask, this checkout, {processes} plain process(es): {rate:.0f} "
                    f"scans/s (wall, {load()}), {cpu_ms:.2f} ms CPU a scan",
                    flush=True,
                )
        ceiling = machine_scaling()
        print(
            f"this machine, 1 -> 2 processes: pure arithmetic {ceiling['arithmetic']:.2f}x, streaming through "
            f"memory {ceiling['streaming']:.2f}x ({load()})",
            flush=True,
        )
        for label in codes:
            if (label, 1) in rates and (label, 2) in rates:
                rate = rates[label, 2]
                rounds = [
                    _round_rate(runs, label, 2, i, short, long) / _round_rate(runs, label, 1, i, short, long)
                    for i in range(args.repeat)
                ]
                print(
                    f"{label}: 1 -> 2 workers {rate / rates[label, 1]:.2f}x (round by round: "
                    f"{', '.join(f'{r:.2f}x' for r in rounds)}); KITTI 00-10 (23,201 scans) at {rate:.0f} scans/s: "
                    f"{23201 / rate / 60:.1f} min"
                )


def _round_rate(runs: dict, label: str, workers: int, round_: int, short: int, long: int) -> float:
    """The marginal scans/s of one round's short and long run."""
    return (long - short) / (runs[label, workers, long][round_][0] - runs[label, workers, short][round_][0])


if __name__ == "__main__":
    run()
