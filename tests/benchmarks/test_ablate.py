"""The ablation benchmark (`benchmarks/ablate.py`) at a tiny budget: its rows, its table, a run end to end."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from tests.helpers import REPO

sys.path.insert(0, str(REPO / "benchmarks"))

import ablate  # noqa: E402


def test_rows_add_each_change_to_the_paper_recipe_or_remove_it_from_quick():
    for mode in ablate.MODES:
        added, removed = ablate.rows("add", mode), ablate.rows("remove", mode)
        assert added[0] == ("paper", "paper", ()) and added[-1] == ("quick", "quick", ())
        assert removed[0] == ("quick", "quick", ()) and removed[-1] == ("paper", "paper", ())
        assert all(recipe == "paper" and flags for _, recipe, flags in added[1:-1])
        assert all(recipe == "quick" and flags for _, recipe, flags in removed[1:-1])
    names = {row for row, _, _ in ablate.rows("add", "uns")}
    assert "paper + truncated ICP mean" in names and "paper + geometry on sup" not in names
    assert "quick - truncated ICP mean" in {
        row for row, _, _ in ablate.rows("remove", "sup")
    }  # quick sup has --geometry


def test_the_summary_gives_mean_and_sample_spread_per_row_and_mode():
    results = [
        {"row": "paper", "mode": "sup", "t_ratio": t, "r_ratio": r} for t, r in ((0.5, 1.0), (0.7, 2.0), (0.9, 3.0))
    ]
    results.append({"row": "quick", "mode": "sup", "t_ratio": 0.4, "r_ratio": 0.3})
    (paper, quick) = ablate.summary(results)
    assert paper[:3] == ("paper", "sup", 3) and paper[3:7] == pytest.approx((0.7, 0.2, 2.0, 1.0))
    assert quick[:4] == ("quick", "sup", 1, 0.4) and np.isnan(quick[4])


@pytest.mark.slow
def test_a_tiny_ablation_runs_and_prints_its_table(tmp_path):
    out = tmp_path / "ablate"
    args = [
        "--seeds",
        "3",
        "--modes",
        "sup,uns",
        "--steps",
        "2",
        "--rows",
        "paper,paper + split heads,quick",
        "--train-frames",
        "40",
        "--held-out-frames",
        "30",
        "--out",
        str(out),
    ]
    result = CliRunner().invoke(ablate.benchmark, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output[-3000:]
    record = json.loads((out / "ablate.json").read_text())
    assert [(r["mode"], r["row"]) for r in record["results"]] == [
        (mode, row) for row in ("paper", "paper + split heads", "quick") for mode in ("sup", "uns")
    ]
    assert all(np.isfinite([r[name] for name in ablate.RATIOS]).all() for r in record["results"])
    assert set(record["controls"]["3"]) == {"identity", "constant velocity", "alignment alone"}
    rerun = CliRunner().invoke(ablate.benchmark, args, catch_exceptions=False)  # resumes: nothing left to run
    assert rerun.exit_code == 0 and "seed 3 " not in rerun.output
    assert json.loads((out / "ablate.json").read_text())["results"] == record["results"]
    table = result.output.split("mean +- sample std over seeds\n")[1].strip().splitlines()
    assert len(table) == 1 + 6 and table[1].split()[:3] == ["paper", "sup", "1"]
    again = CliRunner().invoke(ablate.benchmark, ["--report", str(out / "ablate.json")])
    assert again.output.strip().splitlines()[-6:] == table[-6:]
    twice = CliRunner().invoke(
        ablate.benchmark, ["--report", str(out / "ablate.json"), "--report", str(out / "ablate.json")]
    )
    assert "seeds 3,3" in twice.output and twice.output.strip().splitlines()[-6].split()[:3] == ["paper", "sup", "2"]


def test_reports_of_runs_at_one_budget_merge_and_other_budgets_are_refused():
    record = {"form": "add", "steps": 100, "train_frames": 150, "held_out_frames": 100}
    first = {**record, "seeds": "61", "results": [{"row": "paper", "mode": "sup", "t_ratio": 0.5, "r_ratio": 1.0}]}
    second = {**record, "seeds": "71", "results": [{"row": "paper", "mode": "sup", "t_ratio": 0.7, "r_ratio": 2.0}]}
    both = ablate.merged([first, second])
    assert both["seeds"] == "61,71" and ablate.summary(both["results"])[0][:4] == (
        "paper",
        "sup",
        2,
        pytest.approx(0.6),
    )
    with pytest.raises(Exception, match="different budgets"):
        ablate.merged([first, {**second, "steps": 1000}])
