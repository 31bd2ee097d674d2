"""Training settings and recipes (`deeplo.config.training`): one declaration for options and recipe keys,
the recipes' defaults, `--print-config`, the paper's recipe."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from deeplo.config.model import ModelConfig
from deeplo.config.training import Augmentation, TrainConfig
from deeplo.io.catalog import CatalogError, load_catalog
from deeplo.network.model import DeepLO
from pipelines.train import command
from tests.helpers import changed_catalog
from tests.helpers.training import error_line, print_config

pytestmark = pytest.mark.usefixtures("one_thread")  # torch on one thread (tests/conftest.py)


def test_every_setting_is_an_option_and_a_recipe_key_from_one_declaration(tmp_path):
    """The options and the recipe schema come from the dataclasses: each model and loss setting is reachable from
    both, an int is accepted for a float, an unknown key is named with the closest valid one."""
    from deeplo.config.training import RECIPE_KEYS, SETTINGS

    options = {p.name for p in command.params}
    assert set(SETTINGS) <= options and set(ModelConfig.__dataclass_fields__) <= set(RECIPE_KEYS)
    assert {
        "icp_truncate",
        "fov_loss",
        "rotation_loss",
        "max_distance",
        "heads",
        "validity",
        "difference",
        "match_columns",
        "norm",
        "wrap",
        "align",
        "align_far",
    } <= set(RECIPE_KEYS)
    flags = print_config(
        "--heads",
        "shared",
        "--no-validity",
        "--match-columns",
        "0",
        "--norm",
        "group",
        "--groups",
        "4",
        "--no-wrap",
        "--no-icp-truncate",
        "--fov-loss",
        "step",
        "--blocks",
        "2,1",
        "--betas",
        "0.8,0.9",
    )
    assert (
        flags["model"]["heads"],
        flags["model"]["validity"],
        flags["model"]["match_columns"],
        flags["model"]["norm"],
        flags["model"]["wrap"],
        flags["model"]["blocks"],
    ) == ("shared", False, 0, "group", False, [2, 1])
    assert (flags["icp_truncate"], flags["fov_loss"], flags["betas"]) == (False, "step", [0.8, 0.9])

    def recipe(values):
        return changed_catalog(lambda d: d["recipes"].update(mine=values), tmp_path, "recipe.yaml")

    resolved = print_config("--recipe", "mine", catalog=recipe({"align_far": 20, "lr": 1, "uns": {"heads": "shared"}}))
    assert resolved["model"]["align_far"] == 20.0 and resolved["lr"] == 1.0 and resolved["model"]["heads"] == "split"
    for values, message in (
        ({"align_fra": 20}, "unknown key 'recipes.mine.align_fra' (did you mean 'align_far'?)"),
        ({"heads": "splt"}, "recipes.mine.heads must be one of shared, split, got 'splt' (did you mean 'split'?)"),
        ({"sup": {"lr": "fast"}}, "recipes.mine.sup.lr must be a number, got 'fast'"),
        ({"max_distance": float("nan")}, "recipes.mine.max_distance must be a finite number"),
        ({"skip": 0}, "recipes.mine.skip must be in [1, 1000], got 0"),
        ({"seed": 3}, "unknown key 'recipes.mine.seed'"),
    ):
        with pytest.raises(CatalogError, match="recipe.yaml") as error:
            load_catalog(recipe(values))
        assert message in str(error.value), str(error.value)


def test_print_config_shows_the_resolved_settings_and_trains_nothing(tmp_path):
    resolved = print_config("--recipe", "quick", "--mode", "uns", "--out", str(tmp_path / "run"))
    assert (resolved["recipe"], resolved["mode"], resolved["out"], resolved["schedule"]) == (
        "quick",
        "uns",
        str(tmp_path / "run"),
        "cosine",
    )
    assert resolved["train"][0][1] == "00" and not (tmp_path / "run").exists()
    assert TrainConfig.from_dict(resolved).as_dict() == resolved


def test_a_recipes_finetune_values_apply_to_runs_from_a_checkpoint(tmp_path):
    """``quick`` ramps the learning rate up from scratch, not from a checkpoint (--init-from); a flag still wins, and
    the ``finetune`` section is checked as the others are."""
    checkpoint = tmp_path / "start.pt"
    checkpoint.write_bytes(b"")  # --print-config reads no weights
    assert print_config("--recipe", "quick")["lr_warmup_steps"] == 50
    assert print_config("--recipe", "quick", "--init-from", str(checkpoint))["lr_warmup_steps"] == 0
    assert (
        print_config("--recipe", "quick", "--init-from", str(checkpoint), "--lr-warmup-steps", "7")["lr_warmup_steps"]
        == 7
    )
    broken = changed_catalog(
        lambda d: d["recipes"].update(mine={"finetune": {"lr_warmup_step": 0}}), tmp_path, "recipe.yaml"
    )
    with pytest.raises(CatalogError, match="recipes.mine.finetune.lr_warmup_step"):
        load_catalog(broken)


def test_the_paper_recipe_is_the_papers_method():
    """``--recipe paper``: FeatNets on the vertex and normal maps alone, the summed features into PoseNet's two heads,
    the paper's losses (untruncated ICP mean, Heaviside field-of-view count, Euler L1, 20-step warm-up) and
    optimiser."""
    for mode in ("sup", "uns"):
        paper = print_config("--recipe", "paper", "--mode", mode)
        model = ModelConfig(**paper["model"])
        assert model == ModelConfig(
            validity=False,
            difference=False,
            match_columns=0,
            heads="shared",
            norm="batch",
            wrap=False,
            align=False,
            align_far=0.0,
        )
        losses = (
            "rotation_loss",
            "icp_truncate",
            "icp_kernel",
            "fov_loss",
            "max_distance",
            "geometry",
            "warmup_steps",
            "skip",
        )
        assert {key: paper[key] for key in losses} == {
            "rotation_loss": "euler",
            "icp_truncate": False,
            "icp_kernel": "l1",
            "fov_loss": "step",
            "max_distance": 1.0,
            "geometry": False,
            "warmup_steps": 20,
            "skip": 1,
        }
        optimiser = (
            "lr",
            "betas",
            "weight_decay",
            "schedule",
            "lr_step_epochs",
            "lr_gamma",
            "lr_warmup_steps",
            "loss_weight_lr",
        )
        assert {key: paper[key] for key in optimiser} == {
            "lr": 1e-4,
            "betas": [0.9, 0.99],
            "weight_decay": 1e-5,
            "schedule": "step",
            "lr_step_epochs": 20,
            "lr_gamma": 0.5,
            "lr_warmup_steps": 0,
            "loss_weight_lr": None,
        }
        assert not Augmentation(**paper["augmentation"]).active and not paper["amp"]
    network = DeepLO(model)
    assert (
        network.vertex_net.stem[0].in_channels == network.normal_net.stem[0].in_channels == 6
    )  # two 3-channel maps each
    assert network.pose_net.rotation_trunk is None and not network.shifts
    assert print_config("--recipe", "paper", "--heads", "split")["model"]["heads"] == "split"  # flags still override


def test_recipes_set_defaults_and_flags_override_them(pairs_store, tmp_path):
    from pipelines.cli import main

    def change(catalog):
        catalog["recipes"]["fast"] = {
            "lr": 2e-3,
            "schedule": "cosine",
            "skip": 2,
            "mirror": True,
            "align": True,
            "loss_weight_lr": 1e-2,
            "uns": {"skip": 1},
        }

    path = changed_catalog(change, tmp_path)
    common = ["--catalog", str(path), "train", "--data", f"{pairs_store}:00", "--max-steps", "1",
              "--loader-workers", "0", "--width", "8", "--device", "cpu"]  # fmt: skip
    runs = {
        "sup": ["--recipe", "fast", "--lr", "5e-4"],
        "uns": ["--recipe", "fast", "--mode", "uns", "--no-align"],
        "plain": [],
    }
    for name, extra in runs.items():
        result = CliRunner().invoke(main, [*common, "--out", str(tmp_path / name), *extra])
        assert result.exit_code == 0, result.output
    sup, uns, plain = (json.loads((tmp_path / name / "config.json").read_text()) for name in runs)
    assert (sup["recipe"], sup["lr"], sup["schedule"], sup["skip"], sup["augmentation"]["mirror"]) == (
        "fast",
        5e-4,
        "cosine",
        2,
        True,
    )
    assert (uns["lr"], uns["skip"]) == (2e-3, 1)  # the recipe's per-mode value wins over its common one
    assert (sup["model"]["align"], uns["model"]["align"], plain["model"]["align"]) == (True, False, False)
    assert (sup["loss_weight_lr"], plain["loss_weight_lr"]) == (1e-2, None)
    defaults = TrainConfig(train=[])  # no --recipe: deeplo's, the settings' defaults
    assert (plain["recipe"], plain["lr"], plain["schedule"], plain["skip"]) == ("deeplo", defaults.lr, "step", 1)
    assert plain["augmentation"] == {"reverse": False, "mirror": False, "yaw_deg": 0.0, "turn_deg": 0.0, "scale": 0.0}
    assert plain["model"] == {**ModelConfig().as_dict(), "width": 8}
    unknown = CliRunner().invoke(main, [*common, "--out", str(tmp_path / "x"), "--recipe", "nope"])
    assert unknown.exit_code != 0 and "no training recipe 'nope'" in error_line(unknown)
    resumed = CliRunner().invoke(
        main, [*common, "--out", str(tmp_path / "sup"), "--resume", "--max-steps", "2", "--no-mirror"]
    )
    assert resumed.exit_code != 0 and "--mirror False differs from the run's True" in error_line(resumed)
