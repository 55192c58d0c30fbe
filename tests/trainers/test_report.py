"""Tests of the run report: loss and evaluation curves as PNG, the history as CSV (veorl_torchrl.trainers.report)."""

from __future__ import annotations

import csv
import json

import pytest
from PIL import Image

from veorl_torchrl.trainers.report import (
    PANELS,
    plot_evaluations,
    plot_history,
    write_history_csv,
    write_metrics,
)

HISTORY = [
    {"update": 2, "stage": "ban", "stage_update": 2, "ban/loss_plan_image": 3.0, "ban/codes_in_use": 4.0},
    {"update": 4, "stage": "ban", "stage_update": 4, "ban/loss_plan_image": 2.5, "ban/codes_in_use": float("nan")},
    {"update": 6, "stage": "policy", "stage_update": 2, "actor/loss_actor": -1.0, "value/loss_value": 0.5},
    {"update": 8, "stage": "policy", "stage_update": 4, "actor/loss_actor": -1.5, "train_time_s": 2.0},
]
EVALUATIONS = [
    {"policy_updates": 0, "episodes": 5, "success_rate": 0.0, "return_mean": 1.0, "return_std": 0.5},
    {"policy_updates": 10, "episodes": 5, "success_rate": 0.4, "return_mean": 3.0, "return_std": 1.0},
]


def _png(path):
    assert path.is_file() and path.stat().st_size > 0
    with Image.open(path) as image:
        assert image.format == "PNG"
        image.load()  # the whole file decodes
        return image.size


def _names(folder):
    return sorted(p.name for p in folder.iterdir())


def test_plot_history_writes_one_row_of_panels_per_stage(tmp_path):
    path = tmp_path / "report" / "losses.png"  # the folder is made
    assert plot_history(HISTORY, path) == path
    assert _png(path) == (1600, 640)  # 16 x 3.2 inches per stage (ban, policy) at 100 dpi
    assert _names(path.parent) == ["losses.png"]


def test_plot_history_without_rows(tmp_path):
    path = plot_history([], tmp_path / "losses.png")
    assert _png(path) == (1600, 320)
    assert _names(tmp_path) == ["losses.png"]


def test_plot_history_of_every_stage_overwrites(tmp_path):
    rows = [
        {"update": i, "stage": stage, **{name: float(i) for _, names in PANELS[stage] for name in names}}
        for i, stage in enumerate(["ban", "world_model", "policy"])
    ]
    path = tmp_path / "losses.png"
    plot_history([], path)
    plot_history(rows, path)
    assert _png(path) == (1600, 960)
    assert _names(tmp_path) == ["losses.png"]


def test_plot_evaluations(tmp_path):
    path = tmp_path / "eval.png"
    assert plot_evaluations(EVALUATIONS, path) == path
    assert _png(path) == (1000, 350)
    assert _names(tmp_path) == ["eval.png"]


@pytest.mark.parametrize(
    "evaluations",
    [
        [],
        [{**e, "success_rate": None} for e in EVALUATIONS],
        [{**e, "predicted_return_mean": 9.0} for e in EVALUATIONS],
    ],
)
def test_plot_evaluations_without_success_rates(tmp_path, evaluations):
    path = plot_evaluations(evaluations, tmp_path / "eval.png")
    assert _png(path) == (1000, 350)
    assert _names(tmp_path) == ["eval.png"]


def test_history_csv_round_trips_rows_with_differing_keys(tmp_path):
    path = tmp_path / "history.csv"
    assert write_history_csv(HISTORY, path) == path
    assert _names(tmp_path) == ["history.csv"]
    with open(path, newline="") as f:
        header, *body = list(csv.reader(f))
    assert header == [
        "update",
        "stage",
        "stage_update",
        "ban/loss_plan_image",
        "ban/codes_in_use",
        "actor/loss_actor",
        "value/loss_value",
        "train_time_s",
    ]  # the union of the keys, in first-seen order
    assert len(body) == len(HISTORY)
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for row, original in zip(rows, HISTORY, strict=True):
        for key in header:
            assert row[key] == (str(original[key]) if key in original else "")  # missing cells are empty
    assert rows[1]["ban/codes_in_use"] == "nan"
    assert float(rows[0]["ban/loss_plan_image"]) == 3.0


def test_history_csv_of_no_rows(tmp_path):
    path = write_history_csv([], tmp_path / "history.csv")
    assert path.read_bytes() == b"\r\n"  # an empty header line
    assert _names(tmp_path) == ["history.csv"]


def test_write_metrics(tmp_path):
    metrics = {"success_rate": 0.4, "updates": 12, "env": "metaworld/button-press"}
    path = write_metrics(tmp_path / "metrics.json", metrics)
    assert json.loads(path.read_text()) == metrics
    assert _names(tmp_path) == ["metrics.json"]
