"""`pipe train`: train DeepLO on frame pairs of Zarr store groups (supervised, unsupervised or both).

The training groups are ``--data STORE --sequences 00-08`` (``STORE:00-08`` for short; every group of
the store without a list); without ``--data``, ``--sequences`` of the ``--dataset``'s catalog store, or the
catalog's ``--split`` (default ``train``) of ``--dataset`` (default ``kitti``). There is no validation unless
``--val`` names groups (the paper has none; ``best.pt`` is then not written): a validation
group may be neither a training group nor in the catalog's ``test`` split of the dataset
whose store it is in. ``--resume`` continues the run in ``--out`` with the settings its
``config.json`` recorded: an option given with another value is an error naming it, except
``--epochs`` and ``--max-steps`` (to train longer); a new run in a folder that holds one needs ``--overwrite``.
One run trains in a folder at a time (``train.lock``), and only on groups whose ingest finished. Multi-GPU /
multi-process: ``torchrun --nproc_per_node=N -m pipelines.cli train ...`` (same options).

Every setting of `TrainConfig`, `Augmentation` and `ModelConfig` is an option, built from its field
(`deeplo.config.settings`): name, type, range, choices, default and help. A catalog recipe sets the same names.
``--print-config`` prints the resolved configuration and exits.
"""

from __future__ import annotations

import contextlib
import json
import os
import typing
from collections.abc import Callable, Iterator
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import click
from click.core import ParameterSource

from deeplo.config import settings
from deeplo.config.model import ModelConfig
from deeplo.config.training import DEFAULT_RECIPE, FINETUNE, MODES, SETTINGS, Augmentation, TrainConfig
from deeplo.runtime.errors import one_line
from pipelines import errors, options
from pipelines.threads import threads_option

GROUP_OPTIONS = ("data", "sequences", "dataset", "split")  # the options that choose the training groups
AUGMENTATION_OPTIONS = tuple(
    f.name for f in settings.specified(Augmentation)
)  # reverse, mirror, yaw_deg, turn_deg, scale
MODEL_OPTIONS = tuple(f.name for f in settings.specified(ModelConfig))  # the network's settings
FLAGS = {"workers": "--loader-workers"}  # settings whose option is not spelled as the field
TYPES = {"device": options.DEVICE}  # settings whose option has a type of its own


class Values(click.ParamType):
    """A comma-separated list of numbers (``1,1,1,1``), for the tuple settings."""

    name = "N,N,..."

    def __init__(self, kind: type) -> None:
        self.kind = kind

    def convert(self, value, param, ctx):
        if isinstance(value, tuple | list):
            return tuple(value)
        try:
            return tuple(self.kind(item) for item in str(value).split(","))
        except ValueError:
            self.fail(f"{value!r} is not a comma-separated list of {self.kind.__name__} values", param, ctx)


def setting_option(cls: type, name: str) -> Callable:
    """The click option of setting ``name`` of ``cls``: its type, range or choices, default and help from the field."""
    rule, default = settings.spec(cls, name), cls.__dataclass_fields__[name].default
    kind, _ = settings.optional_inner(settings.field_type(cls, name))
    flag = FLAGS.get(name, "--" + name.replace("_", "-"))
    if kind is bool:
        return click.option(f"{flag}/--no-{flag[2:]}", name, default=default, show_default=True, help=rule.help)
    if name in TYPES:
        kind_type = TYPES[name]
    elif typing.get_origin(kind) is tuple:
        kind_type = Values(typing.get_args(kind)[0])
    elif rule.choices:
        kind_type = click.Choice(rule.choices)
    elif rule.low is not None or rule.high is not None:
        ranged = click.IntRange if kind is int else click.FloatRange
        kind_type = ranged(min=rule.low, max=rule.high, min_open=rule.low_open)
    else:
        kind_type = kind
    return click.option(flag, name, type=kind_type, default=default, show_default=default is not None, help=rule.help)


def setting_options(command: Callable) -> Callable:
    """Every `SETTINGS` option on ``command``, in the classes' field order."""
    for name in reversed(SETTINGS):
        command = setting_option(SETTINGS[name], name)(command)
    return command


def parse_data(spec: str, sequences: str | None = None) -> list[tuple[str, str]]:
    """``STORE[:group,...]`` (or ``STORE`` and ``--sequences``) -> ``[(STORE, group), ...]``; without groups, all the
    store's."""
    url, groups = options.data_groups(spec, sequences)
    return [(url, group) for group in groups]


def catalog_section(ctx: click.Context, dataset: str) -> dict[str, Any]:
    """The catalog's section of ``dataset`` (its store and splits)."""
    catalog = options.catalog(ctx)
    if dataset not in catalog or "splits" not in catalog[dataset]:
        raise click.ClickException(f"the catalog has no dataset {dataset!r} with splits")
    return catalog[dataset]


def catalog_groups(ctx: click.Context, dataset: str, split: str) -> list[tuple[str, str]]:
    """The ``(store url, group)`` of a catalog split."""
    section = catalog_section(ctx, dataset)
    if split not in section["splits"]:
        raise click.ClickException(f"catalog {dataset}.splits has no split {split!r} (has {sorted(section['splits'])})")
    return [(section["store"]["url"], group) for group in section["splits"][split]]


def validation_groups(
    ctx: click.Context, specs: tuple[str, ...], train_groups: list[tuple[str, str]]
) -> list[tuple[str, str]]:
    """The ``--val`` groups, refused when one is a training group or in the catalog's test split of its store's
    dataset."""
    groups = [g for spec in specs for g in parse_data(spec)]
    if not groups:
        return []
    training = {(_store_key(url), group) for url, group in train_groups}
    datasets = {
        _store_key(section["store"]["url"]): (name, section["splits"]["test"])
        for name, section in options.catalog(ctx).items()
        if isinstance(section, dict) and "splits" in section
    }
    for url, group in groups:
        if (_store_key(url), group) in training:
            raise click.ClickException(
                f"--val {url}:{group} is also a training group: validate on groups you do not train on"
            )
        dataset, test = datasets.get(_store_key(url), (None, []))
        if group in test:
            raise click.ClickException(
                f"--val {url}:{group} is in the catalog's {dataset} test split: never choose on the test set"
            )
    return groups


def recipe_values(ctx: click.Context, name: str, mode: str, finetune: bool = False) -> dict[str, Any]:
    """The settings of catalog recipe ``name`` for ``mode``: its ``sup``/``uns``/``auto`` values over the common ones,
    and with ``finetune`` (a run from a checkpoint) its ``finetune`` values over those."""
    recipes = options.catalog(ctx).get("recipes", {})
    if name not in recipes:
        if name == DEFAULT_RECIPE:
            return {}
        raise click.ClickException(
            f"the catalog has no training recipe {name!r} (has {sorted(recipes) or 'none'})"
            f"{settings.closest(name, recipes)}"
        )
    recipe = recipes[name]
    return {
        **{k: v for k, v in recipe.items() if k not in (*MODES, FINETUNE)},
        **recipe.get(mode, {}),
        **(recipe.get(FINETUNE, {}) if finetune else {}),
    }


def with_recipe(ctx: click.Context, params: dict[str, Any]) -> dict[str, Any]:
    """``params`` with the recipe's values wherever the command line left the default."""
    recipe = recipe_values(ctx, params["recipe"], params["mode"], params["init_from"] is not None)
    return {**params, **{k: v for k, v in recipe.items() if ctx.get_parameter_source(k) in _DEFAULTS}}


def config_values(params: dict[str, Any], model: ModelConfig = ModelConfig()) -> dict[str, Any]:
    """Flat command options as `TrainConfig` fields (the augmentation and model options nested)."""
    values = {k: v for k, v in params.items() if k not in (*AUGMENTATION_OPTIONS, *MODEL_OPTIONS)}
    if any(k in params for k in AUGMENTATION_OPTIONS):
        values["augmentation"] = Augmentation(**{k: params[k] for k in AUGMENTATION_OPTIONS if k in params})
    if any(k in params for k in MODEL_OPTIONS):
        values["model"] = replace(model, **{k: params[k] for k in MODEL_OPTIONS if k in params})
    return values


def _store_key(url: str) -> str:
    """A store URL in one spelling: local paths (``file://`` ones too) absolute, no trailing slash."""
    local = url.removeprefix("file://")
    return local.rstrip("/") if "://" in local else str(Path(local).resolve())


def resumed_config(
    ctx: click.Context,
    params: dict[str, Any],
    train_groups: Callable[[], list[tuple[str, str]]],
    val_groups: Callable[[list[tuple[str, str]]], list[tuple[str, str]]],
) -> TrainConfig:
    """The run in ``--out`` as its config.json recorded it; an option given with another value is an error naming it."""
    from deeplo.config.run import load_run_config, run_changes

    recorded = load_run_config(Path(params["out"]))
    given = {name for name in ctx.params if ctx.get_parameter_source(name) not in _DEFAULTS}
    chosen = {name: params[name] for name in given & set(params) - {"out", "resume"}}
    if given & set(AUGMENTATION_OPTIONS):  # the recorded values of the augmentation options not given
        chosen = {**asdict(recorded.augmentation), **chosen}
    wanted = config_values(chosen, recorded.model)
    if given & set(GROUP_OPTIONS):
        wanted["train"] = train_groups()
    if "val" in given:
        wanted["val"] = val_groups(wanted.get("train", recorded.train))
    config = replace(recorded, **wanted, out=params["out"], resume=True)
    changes = run_changes(recorded, config)
    if changes:
        differences = "; ".join(
            f"{_option(key, given)} {_show(new)} differs from the run's {_show(old)}"
            for key, (new, old) in changes.items()
        )
        raise click.ClickException(
            f"{differences} (--resume continues the run as recorded; only --epochs and --max-steps may change)"
        )
    return config


_DEFAULTS = (ParameterSource.DEFAULT, ParameterSource.DEFAULT_MAP)
LOCK = "train.lock"  # held in the run folder while a run trains there
RUN_FILES = ("config.json", "metrics.jsonl", "last.pt", "best.pt")  # a run's files (and TensorBoard's events)


def check_finished(groups: list[tuple[str, str]]) -> None:
    """Refuse groups whose ingest did not finish (some frames not done), as `pipe infer` does, naming how many are."""
    from deeplo.io import store

    for url, group in groups:
        done = store.read_checked(url, group, store.open_group(url, group), "done")
        if not done.all():
            raise click.ClickException(
                f"{url}/{group}: {int(done.sum())} of {len(done)} frames done (its ingest did not "
                "finish); rerun the ingest to finish the store before training on it"
            )


@contextlib.contextmanager
def held_run_folder(out: Path) -> Iterator[None]:
    """The run folder's lock (`LOCK`); a folder that the lock made is removed again when the run stops before writing
    anything in it (a refused option, a missing store)."""
    existed = out.exists()
    try:
        with errors.locks([out / LOCK], [str(out)]):
            yield
    except BaseException:
        if not existed and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        raise


def clear_run_folder(out: Path, overwrite: bool) -> None:
    """Before a new run writes anything: refuse a folder that holds a run, unless ``overwrite``, which removes its
    files."""
    held = sorted(
        p
        for p in out.glob("*")
        if p.name in RUN_FILES or p.name.startswith("events.out.tfevents") or p.suffix == ".partial"
    )
    if held and not overwrite:
        raise click.ClickException(
            f"{out}: holds a run ({', '.join(p.name for p in held)}); --resume continues it, --overwrite replaces it"
        )
    for path in held:
        path.unlink()


def _saved_note(out: Path) -> str:
    """What an interrupted run keeps: the step of its last.pt (saved at each epoch's end and at --max-steps)."""
    import torch

    if not (out / "last.pt").is_file():
        return "no checkpoint saved yet; rerun with --overwrite to start again"
    step = torch.load(out / "last.pt", map_location="cpu", weights_only=True)["step"]
    return f"{out / 'last.pt'} (step {step}) is kept; `pipe train --out {out} --resume` continues from it"


def _option(key: str, given: set[str]) -> str:
    """The option that sets a config key."""
    if key == "train":
        return "--" + next(name for name in GROUP_OPTIONS if name in given)
    return "--" + key.removeprefix("model.").removeprefix("augmentation.").replace("_", "-")


def _show(value: Any) -> str:
    """A recorded value as the user writes it (groups as STORE:group lists)."""
    if isinstance(value, list) and all(isinstance(g, list) and len(g) == 2 for g in value):
        return ",".join(f"{url}:{group}" for url, group in value) or "none"
    return str(value)


@click.command("train", context_settings=options.STAGE_SETTINGS)
@click.option(
    "--data",
    "data",
    multiple=True,
    metavar="STORE[:SEQ,...]",
    help="Training store (repeatable); STORE:00,01 is short for --data STORE --sequences 00,01. Default: the catalog "
    "split.",
)
@click.option(
    "--sequences",
    metavar="SEQ[,SEQ...]",
    help="Training groups of each --data (or the --dataset's) store, e.g. 00-08. Default: all.",
)
@click.option(
    "--val",
    "val",
    multiple=True,
    metavar="STORE[:SEQ,...]",
    help="Validation groups (repeatable; best.pt is the best of them; never a training or test group). Default: none.",
)
@click.option("--dataset", default="kitti", show_default=True, help="Catalog dataset for the default splits.")
@click.option("--split", default="train", show_default=True, help="Catalog split to train on when --data is not given.")
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    callback=options.outside_stores,
    help="Run folder (not inside a store); one holding a run needs --resume or --overwrite.",
)
@click.option(
    "--overwrite", is_flag=True, help="Start a new run in an --out that holds one, removing that run's files first."
)
@click.option(
    "--init-from",
    type=click.Path(dir_okay=False, path_type=Path),
    callback=options.checkpoint_option,
    help="Start from this checkpoint's weights (transfer learning); 'default': the checkpoint shipped with the "
    "package.",
)
@click.option(
    "--print-config", is_flag=True, help="Print the resolved configuration (JSON, as config.json records it) and exit."
)
@setting_options
@options.storage_options
@threads_option
@click.pass_context
def command(
    ctx: click.Context,
    data: tuple[str, ...],
    sequences: str | None,
    val: tuple[str, ...],
    dataset: str,
    split: str,
    **params,
) -> None:
    """Train DeepLO on frame pairs from Zarr stores; writes OUT/{config.json,metrics.jsonl,last.pt} (and best.pt with --val)."""  # noqa: E501 - docs/cli.md prints this line as it is
    print_config = params.pop("print_config")
    overwrite = params.pop("overwrite")
    if params["out"] is None and not print_config:
        raise click.UsageError("Missing option '--out'.")
    if overwrite and params["resume"]:
        raise click.UsageError("--resume continues the run in --out and --overwrite replaces it: give one")
    params["out"] = str(params["out"] or TrainConfig.out)
    params["init_from"] = str(params["init_from"]) if params["init_from"] else None

    def train_groups() -> list[tuple[str, str]]:
        if data:
            return [g for spec in data for g in parse_data(spec, sequences)]
        if sequences:
            return parse_data(catalog_section(ctx, dataset)["store"]["url"], sequences)
        return catalog_groups(ctx, dataset, split)

    rank0 = int(os.environ.get("RANK", "0")) == 0  # under torchrun, rank 0 holds the run folder
    out = Path(params["out"])
    try:  # the run folder's lock first: a second run there is refused before any setup
        with held_run_folder(out) if rank0 and not print_config else contextlib.nullcontext():
            if params["resume"]:
                config = resumed_config(ctx, params, train_groups, lambda groups: validation_groups(ctx, val, groups))
            else:
                groups = train_groups()
                config = TrainConfig(
                    train=groups, val=validation_groups(ctx, val, groups), **config_values(with_recipe(ctx, params))
                )
            if print_config:
                click.echo(json.dumps(config.as_dict(), indent=2))
                return
            from deeplo.training.trainer import train

            check_finished([*config.train, *config.val])
            if rank0 and not config.resume:
                clear_run_folder(out, overwrite)
            errors.on_interrupt(lambda: _saved_note(out))
            result = train(config)
    except (ValueError, KeyError, OSError) as error:
        raise click.ClickException(one_line(error)) from None
    if int(os.environ.get("RANK", "0")) == 0:  # under torchrun, rank 0 speaks for all
        metrics = "".join(f", {k} {v:.4g}" for k, v in result.items() if k != "step")
        click.echo(f"train: {result['step']} steps in {config.out}{metrics}")


if __name__ == "__main__":  # `python -m pipelines.train ...`, e.g. under torchrun
    command()
