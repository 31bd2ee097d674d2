"""The tables of a report (`deeplo.evaluate.report`)."""

from __future__ import annotations

import pytest

from deeplo.evaluate.report import evaluate_sequence, table_csv, table_markdown, table_row
from tests.helpers.evaluate import smooth_trajectory


def test_tables():
    gt = smooth_trajectory()
    pred = gt.copy()
    pred[:, :3, 3] *= 1.02
    row = table_row({"00": evaluate_sequence(gt, pred, alignment="none")})
    rows = {"DeepLO": row, "Paper": {"00": (1.5, 0.75)}}
    markdown = table_markdown(rows)
    assert markdown.splitlines()[0] == "| Method | 00 t_rel | 00 r_rel | mean t_rel | mean r_rel |"
    assert markdown.splitlines()[3] == "| Paper | 1.50 | 0.75 |  |  |"
    csv_lines = table_csv(rows, columns=["00"]).splitlines()
    assert csv_lines[0] == "Method,00 t_rel,00 r_rel" and csv_lines[2] == "Paper,1.5,0.75"
    assert float(csv_lines[1].split(",")[1]) == pytest.approx(row["00"][0])
