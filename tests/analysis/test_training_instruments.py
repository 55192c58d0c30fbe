"""The training instruments of a run folder, from a hand-made history.csv and metrics.json."""

from __future__ import annotations

import json

from veorl_torchrl.analysis.training_instruments import (
    FIGURE_FILE,
    read_history,
    run_instruments,
    training_instruments,
)
from veorl_torchrl.trainers.report import write_history_csv

PNG = b"\x89PNG\r\n\x1a\n"
ROWS = [
    {"update": 10, "stage": "ban", "ban/codes_in_use": 3.0, "ban/perplexity": 2.5, "ban/embed_var": 0.1},
    {"update": 20, "stage": "ban", "ban/codes_in_use": 6.0, "ban/perplexity": 4.0, "ban/embed_var": 0.01},
    {"update": 30, "stage": "world_model", "world_model/trunk_kl": 8.0, "world_model/plan_target_length": 12.0},
    {"update": 40, "stage": "world_model", "world_model/trunk_kl": 5.0, "world_model/plan_source_length": 4.0},
    {"update": 50, "stage": "world_model", "world_model/trunk_kl": 3.0, "world_model/plan_target_length": 9.0},
    {"update": 60, "stage": "policy", "actor/entropy": -1.0, "actor/reward_intrinsic": -2.0, "actor/loss": 0.5},
]


def test_instruments_of_a_hand_made_history(tmp_path):
    write_history_csv(ROWS, tmp_path / "history.csv")
    evaluations = [
        {"policy_updates": 0, "return_mean": 1.0, "predicted_return_mean": 0.5},
        {"policy_updates": 10, "return_mean": 2.0},  # no prediction: left out
        {"policy_updates": 20, "return_mean": 1.5, "predicted_return_mean": 4.0},
    ]
    (tmp_path / "metrics.json").write_text(json.dumps({"evaluations": evaluations}))
    instruments, figure = run_instruments(tmp_path, tmp_path / "out", free_nats=2.0)
    assert figure == tmp_path / "out" / FIGURE_FILE and figure.read_bytes()[:8] == PNG
    stages = instruments["stages"]
    assert set(stages) == {"ban", "world_model", "policy"}
    codes = {"first": 3.0, "last": 6.0, "first_update": 10, "last_update": 20, "logged": 2}
    assert stages["ban"]["ban/codes_in_use"] == codes and stages["ban"]["ban/embed_var"]["last"] == 0.01
    assert set(stages["ban"]) == {"ban/codes_in_use", "ban/perplexity", "ban/embed_var"}  # unlogged: skipped
    kl = stages["world_model"]["world_model/trunk_kl"]
    assert (kl["first"], kl["last"], kl["logged"]) == (8.0, 3.0, 3)
    length = stages["world_model"]["world_model/plan_target_length"]
    assert (length["first"], length["last"], length["last_update"]) == (12.0, 9.0, 50)
    assert stages["world_model"]["world_model/plan_source_length"]["first"] == 4.0
    assert set(stages["policy"]) == {"actor/entropy", "actor/reward_intrinsic"}  # actor/loss is no instrument
    assert instruments["trunk_kl_over_free_nats"] == {"free_nats": 2.0, "first": 4.0, "last": 1.5}
    assert instruments["imagined_vs_real"] == {
        "policy_updates": [0, 20],
        "return_mean": [1.0, 1.5],
        "predicted_return_mean": [0.5, 4.0],
        "last_gap": 2.5,
    }
    assert json.loads(json.dumps(instruments)) == instruments


def test_instruments_without_logs(tmp_path):
    assert run_instruments(tmp_path, tmp_path) == ({"missing": "history.csv"}, None)
    write_history_csv([{"update": 1, "stage": "ban", "ban/loss": 2.0}], tmp_path / "history.csv")
    instruments, figure = run_instruments(tmp_path, tmp_path)  # no instrument column, no free nats, no metrics
    missing = {"missing": "metrics.json"}
    assert instruments == {"stages": {}, "trunk_kl_over_free_nats": None, "imagined_vs_real": missing}
    assert figure.read_bytes()[:8] == PNG


def test_read_history_keeps_the_stage_and_numbers_only(tmp_path):
    (tmp_path / "history.csv").write_text("update,stage,ban/perplexity,note\n1,ban,2.5,x\n2,policy,,\n")
    assert read_history(tmp_path / "history.csv") == [
        {"update": 1.0, "stage": "ban", "ban/perplexity": 2.5},
        {"update": 2.0, "stage": "policy"},
    ]


def test_no_ratio_without_positive_free_nats():
    for free_nats in (0.0, None):
        assert training_instruments(ROWS, free_nats=free_nats)["trunk_kl_over_free_nats"] is None
