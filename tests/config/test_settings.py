"""Values checked for sense, from one place (`deeplo.config.settings`): the catalog's dataset parameters and recipes,
the dataclasses they build, and unreadable catalog files, each refused in one line naming the file and the key."""

from __future__ import annotations

import math

import pytest
from click.testing import CliRunner

from deeplo.io.catalog import CatalogError, load_catalog
from deeplo.io.store import GroupLayout, MapCodec
from deeplo.maps.normals import NormalParams
from deeplo.maps.projection import ProjectionParams
from pipelines.cli import main
from tests.helpers import REPO_CATALOG, changed_catalog


def section(*keys):
    """A change that sets ``value`` at the key path ``keys`` of the catalog."""

    def change(value):
        def apply(data):
            node = data
            for key in keys[:-1]:
                node = node[key]
            node[keys[-1]] = value

        return apply

    return change


@pytest.mark.parametrize(
    ("keys", "value", "message"),
    [
        (("kitti", "normals", "range_gate"), math.nan, "kitti.normals.range_gate must be a finite number, got nan"),
        (("kitti", "normals", "range_gate"), 0, "kitti.normals.range_gate must be in (0, 100], got 0.0"),
        (
            ("kitti", "store", "codec", "vertex_step"),
            math.inf,
            "kitti.store.codec.vertex_step must be a finite number, got inf",
        ),
        (("kitti", "projection", "res_v"), -0.5, "kitti.projection.res_v must be in [0.01, 10], got -0.5"),
        (("kitti", "projection", "fov_up"), math.inf, "kitti.projection.fov_up must be a finite number, got inf"),
        (
            ("kitti", "store", "frames_per_block"),
            1e9,
            "kitti.store.frames_per_block must be an integer, got 1000000000.0",
        ),
        (
            ("kitti", "store", "frames_per_block"),
            10**9,
            "kitti.store.frames_per_block must be in [1, 1024], got 1000000000",
        ),
        (("kitti", "store", "frames_per_block"), 0, "kitti.store.frames_per_block must be in [1, 1024], got 0"),
        (
            ("kitti", "store", "codec", "compressor"),
            "lzma",
            "kitti.store.codec.compressor must be one of blosclz, lz4, lz4hc, zlib, zstd, got 'lzma' (did you mean "
            "'lz4'?)",
        ),
        (("kitti", "store", "codec", "level"), 12, "kitti.store.codec.level must be in [0, 9], got 12"),
        (
            ("kitti", "store", "codec", "compresor"),
            "lz4",
            "unknown key 'kitti.store.codec.compresor' (did you mean 'compressor'?)",
        ),
        (("kitti", "store", "sharded"), "yes", "kitti.store.sharded must be true or false, got 'yes'"),
        (("oxford", "submaps", "half_length"), math.nan, "oxford.submaps.half_length must be a finite number, got nan"),
        (("recipes", "quick", "lr"), math.inf, "recipes.quick.lr must be a finite number, got inf"),
    ],
)
def test_catalog_values_are_checked_for_sense(keys, value, message, tmp_path):
    path = changed_catalog(section(*keys)(value), tmp_path)
    with pytest.raises(CatalogError) as error:
        load_catalog(path)
    assert str(error.value) == f"{path}: {message}"
    result = CliRunner().invoke(main, ["--catalog", str(path), "ingest-kitti"])
    assert result.exit_code != 0 and result.output.strip().splitlines()[-1] == f"Error: {path}: {message}"


def test_an_int_is_a_float_and_the_shipped_catalog_loads(tmp_path):
    path = changed_catalog(section("kitti", "normals", "range_gate")(1), tmp_path)
    assert load_catalog(path)["kitti"]["normals"]["range_gate"] == 1
    assert NormalParams(range_gate=1).range_gate == 1.0 and isinstance(NormalParams(range_gate=1).range_gate, float)
    assert load_catalog(REPO_CATALOG)["kitti"]["store"]["frames_per_block"] == 32


def test_the_dataclasses_refuse_what_the_catalog_refuses():
    """Store metadata and code build the same classes, so a value is checked wherever it comes from."""
    for build in (
        lambda: NormalParams(range_gate=math.nan),
        lambda: MapCodec(vertex_step=math.inf),
        lambda: MapCodec(compressor="lzma"),
        lambda: ProjectionParams(res_h=0),
        lambda: GroupLayout(ProjectionParams(), NormalParams(), MapCodec(), frames_per_block=0),
    ):
        with pytest.raises(ValueError):
            build()


@pytest.mark.parametrize(
    ("content", "message"),
    [(b"\x89PNG\r\n\x1a\n\x00\xff\xfe binary", "not a text file"), (b"kitti: [unclosed", "not valid YAML")],
)
def test_a_binary_or_broken_catalog_file_is_one_line_naming_it(content, message, tmp_path):
    path = tmp_path / "catalog.yaml"
    path.write_bytes(content)
    result = CliRunner().invoke(main, ["--catalog", str(path), "ingest-kitti"])
    assert result.exit_code != 0 and len(result.output.strip().splitlines()) == 1
    assert result.output.startswith(f"Error: {path}: {message}")


def test_an_unreadable_catalog_file_is_one_line_naming_it(tmp_path):
    path = tmp_path / "catalog.yaml"
    path.write_text(REPO_CATALOG.read_text())
    path.chmod(0)
    try:
        if path.open("rb"):  # root reads anything: nothing to refuse
            pytest.skip("running as a user who can read a file without permissions")
    except PermissionError:
        pass
    finally:
        result = CliRunner().invoke(main, ["--catalog", str(path), "ingest-kitti"])
        path.chmod(0o644)
    assert result.exit_code != 0 and result.output.strip() == f"Error: {path}: cannot be read (Permission denied)"
