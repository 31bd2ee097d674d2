"""The data catalog: dataset paths and parameters, validated on load.

A catalog is a YAML mapping with one section per dataset (``kitti``; ``oxford``,
optional) and a ``sample`` section for the generated data. Relative paths are resolved
against the catalog file's folder (the built-in catalog's against the working directory); a null path
(``oxford.extrinsics``) stays null. Unknown keys, wrong types and missing keys are reported as one-line
`CatalogError` messages naming the file and key path. The values of the dataset parameters and recipes are
checked by their dataclasses' declarations (`deeplo.config.settings`: types, finiteness, ranges, choices), the same
that check them everywhere else.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from deeplo.config import settings
from deeplo.config.model import ModelConfig
from deeplo.config.training import FINETUNE, MODES, RECIPE_KEYS, SETTINGS
from deeplo.io.store import GroupLayout, MapCodec
from deeplo.io.submaps import SubmapParams
from deeplo.maps.normals import NormalParams
from deeplo.maps.projection import ProjectionParams


class CatalogError(ValueError):
    """The catalog file is missing, not YAML, or does not match the schema."""


NUMBER = (int, float)
OPTIONAL_STR = (str, type(None))


@dataclass(frozen=True)
class Setting:
    """A schema leaf checked as field ``name`` of the dataclass ``owner`` (`deeplo.config.settings`: type, range,
    choices)."""

    owner: type
    name: str


def leaves(owner: type, *names: str) -> dict[str, Setting]:
    """The schema of ``owner``'s settings (those named, or all of them)."""
    return {f.name: Setting(owner, f.name) for f in settings.specified(owner) if not names or f.name in names}


PROJECTION = {**leaves(ProjectionParams), "width": int, "height": int}  # width, height: checked against the others
NORMALS = leaves(NormalParams)
CODEC = leaves(MapCodec)
STORE = {"url": str, "codec": CODEC, **leaves(GroupLayout, "frames_per_block", "sharded")}
SPLITS = {"train": [str], "test": [str]}  # disjoint; there is no validation split (`pipe train --val` names groups)
DATASET = {  # what every dataset section has, besides its list of sequences or traversals
    "raw_root": str,
    "splits": SPLITS,
    "sensor": str,
    "projection": PROJECTION,
    "normals": NORMALS,
    "store": STORE,
}
SUBMAPS = leaves(SubmapParams)
INS = {"max_gap_us": int, "good_statuses": [str]}


class Some(dict):
    """A mapping schema whose keys may each be left out."""


TRAINING = {name: Setting(SETTINGS[name], name) for name in RECIPE_KEYS}  # every setting of a run a recipe may set
RECIPE = Some(
    {**TRAINING, **{section: Some(TRAINING) for section in (*MODES, FINETUNE)}}
)  # per-mode, then fine-tune values win
TYPES = {str: str}  # a mapping with free keys: traversal -> the paper's traversal type (Long, Alternate, Short)
SCHEMA: dict[str, Any] = {
    "kitti": {**DATASET, "sequences": [str]},
    "sample": {"out": str, "kitti_frames": int, "robotcar_length_m": NUMBER, "seed": int},
}
OPTIONAL: dict[str, Any] = {  # sections a catalog may leave out (their stage then refuses to run)
    "oxford": {
        **DATASET,
        "traversals": [str],
        "types": TYPES,
        "extrinsics": OPTIONAL_STR,
        "submaps": SUBMAPS,
        "ins": INS,
    },
    "recipes": {str: RECIPE},  # `pipe train --recipe NAME`: named training settings
}
PATH_KEYS = ("raw_root", "url", "out", "extrinsics")


def register_section(name: str, schema: dict[str, Any]) -> None:
    """Declare an optional catalog section (e.g. ``oxford``) and its schema."""
    OPTIONAL[name] = schema


BUILT_IN = resources.files("deeplo").joinpath("resources", "data_catalog.yaml")  # the checkout's data_catalog.yaml


def load_catalog(path: Path, base: Path | None = None) -> dict[str, Any]:
    """Read, validate and path-resolve a catalog file (relative paths against ``base``, default its folder)."""
    if not path.is_file():
        raise CatalogError(f"{path}: catalog file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except UnicodeDecodeError:
        raise CatalogError(f"{path}: not a text file (a catalog is UTF-8 YAML)") from None
    except OSError as error:
        raise CatalogError(f"{path}: cannot be read ({error.strerror or error})") from None
    except yaml.YAMLError as error:
        raise CatalogError(f"{path}: not valid YAML ({str(error).splitlines()[0]})") from None
    schema = {**SCHEMA, **{k: v for k, v in OPTIONAL.items() if isinstance(data, dict) and k in data}}
    _validate(data, schema, path, "")
    _check_dataset_parameters(data, path)
    return _resolve_paths(data, path.parent if base is None else base)


def load_built_in_catalog() -> dict[str, Any]:
    """The catalog shipped in the package, its relative paths taken from the working directory."""
    with resources.as_file(BUILT_IN) as path:
        return load_catalog(path, base=Path.cwd())


def layout(section: dict[str, Any]) -> GroupLayout:
    """The store layout (projection, normals, codec, sharding) of a dataset section."""
    projection_values = {k: v for k, v in section["projection"].items() if k not in ("width", "height")}
    return GroupLayout(
        projection=ProjectionParams(**projection_values),
        normals=NormalParams(**section["normals"]),
        codec=MapCodec(**section["store"]["codec"]),
        frames_per_block=section["store"]["frames_per_block"],
        sharded=section["store"]["sharded"],
    )


def _validate(value: Any, schema: Any, path: Path, where: str) -> None:
    if isinstance(schema, dict) and list(schema) == [str]:
        if not isinstance(value, dict):
            raise CatalogError(f"{path}: {where} must be a mapping, got {type(value).__name__}")
        for key, item in value.items():
            _validate(key, str, path, f"{where} key")
            _validate(item, schema[str], path, _join(where, key))
    elif isinstance(schema, dict):
        if not isinstance(value, dict):
            raise CatalogError(f"{path}: {where or 'top level'} must be a mapping, got {type(value).__name__}")
        for key in value:
            if key not in schema:
                hint = settings.closest(str(key), schema) or f" (expected one of {sorted(schema)})"
                raise CatalogError(f"{path}: unknown key {_join(where, key)!r}{hint}")
        for key, sub_schema in schema.items():
            if key in value:
                _validate(value[key], sub_schema, path, _join(where, key))
            elif not isinstance(schema, Some):
                raise CatalogError(f"{path}: missing key {_join(where, key)!r}")
    elif isinstance(schema, Setting):
        try:
            settings.checked(schema.owner, schema.name, value, where)
        except ValueError as error:
            raise CatalogError(f"{path}: {error}") from None
    elif isinstance(schema, list):
        if not isinstance(value, list):
            raise CatalogError(f"{path}: {where} must be a list, got {type(value).__name__}")
        for i, item in enumerate(value):
            _validate(item, schema[0], path, f"{where}[{i}]")
    elif not isinstance(value, schema) or (isinstance(value, bool) and schema is not bool):
        names = " or ".join(
            "null" if t is type(None) else t.__name__ for t in (schema if isinstance(schema, tuple) else (schema,))
        )
        raise CatalogError(f"{path}: {where} must be {names}, got {value!r}")


def _check_dataset_parameters(data: dict[str, Any], path: Path) -> None:
    for name, section in data.items():
        if not isinstance(section, dict) or "projection" not in section:
            continue
        try:
            params = layout(section)
            if "submaps" in section:
                SubmapParams(**section["submaps"])
        except ValueError as error:
            raise CatalogError(f"{path}: {name}: {error}") from None
        stated = section["projection"]
        if (stated["width"], stated["height"]) != (params.projection.width, params.projection.height):
            raise CatalogError(
                f"{path}: {name}.projection width/height {stated['width']}x{stated['height']} disagree with the "
                f"field of view and resolution, which give {params.projection.width}x{params.projection.height}"
            )
        known = set(section.get("sequences", section.get("traversals", [])))
        named = {f"splits.{split}": members for split, members in section.get("splits", {}).items()}
        for where, members in {**named, "types": section.get("types", {})}.items():
            unknown = sorted(set(members) - known)
            if unknown:
                raise CatalogError(f"{path}: {name}.{where} names unknown entries {unknown}")
        shared = sorted(set(section["splits"]["train"]) & set(section["splits"]["test"])) if "splits" in section else []
        if shared:
            raise CatalogError(
                f"{path}: {name}.splits.train and .test share {shared}: never train or choose on the test set"
            )


def _resolve_paths(value: Any, base: Path) -> Any:
    if isinstance(value, dict):
        return {k: _resolve_path(v, base) if k in PATH_KEYS else _resolve_paths(v, base) for k, v in value.items()}
    if isinstance(value, list):
        return [_resolve_paths(v, base) for v in value]
    return value


def _resolve_path(value: str | None, base: Path) -> str | None:
    if value is None or "://" in value or Path(value).is_absolute():
        return value
    return str((base / value).resolve())


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def recipe_model_config(recipe: str) -> ModelConfig:
    """The network settings of the built-in catalog's ``recipe``."""
    values = load_built_in_catalog()["recipes"][recipe]
    return ModelConfig(**{key: value for key, value in values.items() if key in ModelConfig.__dataclass_fields__})
