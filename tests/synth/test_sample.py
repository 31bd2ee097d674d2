"""The generated sample (`deeplo.synth.sample`, `pipe make-sample`): every sensor offered, what it wrote said,
a held-out traversal with its own seed."""

from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner

from deeplo.io.formats import robotcar
from deeplo.synth.kitti import SENSORS
from deeplo.synth.sample import SENSOR_NAMES
from pipelines.cli import main
from tests.helpers.robotcar import NAME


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


def test_make_sample_offers_every_sensor():
    assert SENSOR_NAMES == tuple(SENSORS)


def test_make_sample_says_what_it_wrote(tmp_path):
    from deeplo.synth.sample import make_sample

    notices: list[str] = []
    make_sample(tmp_path, 2, 0, 0.0, 0.0, seed=0, notice=notices.append)
    (line,) = notices
    assert line.startswith(f"make-sample: KITTI-format sequence 00 (2 scans) in {tmp_path / 'kitti'} (")
    assert line.endswith("; no 01 (0 scans asked)")
    assert sorted(p.name for p in (tmp_path / "kitti" / "sequences").iterdir()) == ["00"]
