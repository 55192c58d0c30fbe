"""Tests of the movement / position NMI against the hidden truth (analysis/hidden_truth.py), on hand-made data.

Both domains: the source clips' side files (actions and positions) and the target episodes' (positions).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from veorl_torchrl.analysis.hidden_truth import (
    hidden_source_truth,
    hidden_target_positions,
    label_truth_report,
    position_cells,
)
from veorl_torchrl.data.hidden_side_files import TARGET_HIDDEN_KEYS, hidden_path, read_hidden, write_hidden


def test_position_cells_split_each_dim_over_its_range():
    positions = torch.tensor([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0], [4.9, 5.1]])
    cells = position_cells(positions, grid=2)
    assert cells.tolist() == [0, 2, 1, 3, 1]  # x-cell * 2 + y-cell; 4.9 -> 0, 5.1 -> 1


def test_codes_that_follow_movement_and_codes_that_follow_position_are_told_apart():
    # a walk on a line: the direction alternates every 4 steps, the position sweeps left then right
    directions = torch.tensor(([1] * 4 + [-1] * 4) * 4)
    actions = torch.stack([directions.float(), torch.zeros(32)], -1)
    actions[0] = 0.0  # row 0: an episode start, no action
    position = torch.cumsum(torch.cat([torch.zeros(1), directions[1:].float()]), 0)
    positions = torch.stack([position, torch.zeros(32)], -1)
    movement_codes = torch.where(directions > 0, 3, 7)
    movement_codes[0] = -1
    report = label_truth_report(movement_codes, 8, actions, positions, clusters=2, grid=4)
    assert report["action_nmi"] == pytest.approx(1.0) and report["codes_in_use"] == 2
    assert report["position_nmi"] < 0.5

    before = torch.cat([positions[:1], positions[:-1]])[:, 0]
    position_codes = position_cells(before[:, None], grid=4)  # codes = the cell of the position before each move
    position_codes[0] = -1
    report = label_truth_report(position_codes, 8, actions, positions, clusters=2, grid=4)
    assert report["position_nmi"] == pytest.approx(1.0)
    assert report["action_nmi"] < report["position_nmi"]


def test_rows_without_truth_are_left_out():
    labels = torch.tensor([-1, 0, 1, 0, 1, -1, 0, 1])
    actions = torch.tensor([[0.0], [1.0], [-1.0], [1.0], [-1.0], [0.0], [np.nan], [np.nan]])
    report = label_truth_report(labels, 4, actions, clusters=2)
    assert report["transitions"] == 4 and report["action_nmi"] == pytest.approx(1.0)
    assert report["position_nmi"] is None


def test_hidden_source_truth_reads_the_side_files_in_cache_order(tmp_path):
    for index, length in ((0, 4), (1, 3)):
        action = np.arange(length * 2, dtype=np.float32).reshape(length, 2) + 100 * index
        episode = {"image": np.zeros((length, 1)), "action": action, "reward": np.zeros(length, np.float32)}
        write_hidden(hidden_path(tmp_path, index), episode, scene="s", positions=action[:, :1] * 2, position_name="x")
    files = ["ep_000000.npz", "ep_000001.npz", "ep_000002.npz"]  # the third clip has no side file
    actions, positions, missing = hidden_source_truth(tmp_path, files, [0, 3, 5], 7)
    assert missing == 1 and actions.shape == (7, 2) and positions.shape == (7, 1)
    assert actions[:3].tolist() == [[0, 1], [2, 3], [4, 5]]  # clip 0 is 3 frames in the cache: its first 3 rows
    assert actions[3:5].tolist() == [[100, 101], [102, 103]]
    assert torch.isnan(actions[5:]).all() and torch.equal(positions[:5, 0], actions[:5, 0] * 2)
    with pytest.raises(ValueError, match="has 3 rows but its clip ep_000001.npz has 4 frames"):
        hidden_source_truth(tmp_path, files[:2], [0, 3], 7)


def test_hidden_target_positions_give_the_target_a_position_nmi(tmp_path):
    # a target set of three episodes (5, 4, 3 frames in the cache); episode 2 was collected before side files existed
    lengths, starts = (5, 4, 3), [0, 5, 9]
    walks = [
        np.stack([np.arange(n, dtype=np.float32) * 3 + 10 * i, np.zeros(n, np.float32)], -1)
        for i, n in enumerate(lengths)
    ]
    for index in (0, 1):
        episode = {"image": np.zeros((lengths[index], 1)), "action": np.ones((lengths[index], 2), np.float32)}
        write_hidden(
            hidden_path(tmp_path, index),
            episode,
            scene="synthetic/reach",
            positions=walks[index],
            keys=TARGET_HIDDEN_KEYS,
        )
        assert "action" not in read_hidden(hidden_path(tmp_path, index))  # the episode file holds the actions
    files = [f"ep_{i:06d}.npz" for i in range(3)]
    positions, missing = hidden_target_positions(tmp_path, files, starts, 12)
    assert missing == 1 and positions.shape == (12, 2)
    assert torch.equal(positions[:9], torch.from_numpy(np.concatenate(walks[:2]))) and torch.isnan(positions[9:]).all()

    # codes that are the position cell before each transition: NMI 1 over the rows with a position
    before = torch.cat([positions[:1], positions[:-1]])
    rows = ~torch.isnan(before).any(-1)
    rows[starts] = False  # episode starts have no transition
    codes = torch.full((12,), -1)
    codes[rows] = position_cells(before[rows], grid=4)
    report = label_truth_report(codes, 16, torch.ones(12, 2), positions, clusters=1, grid=4)
    assert report["position_nmi"] == pytest.approx(1.0)
    assert report["position_cells"] == int(codes[rows].unique().numel()) > 1


def test_hidden_target_positions_of_an_old_set_are_none_and_all_missing(tmp_path):
    positions, missing = hidden_target_positions(tmp_path, ["ep_000000.npz", "ep_000001.npz"], [0, 4], 7)
    assert positions is None and missing == 2
    report = label_truth_report(torch.tensor([-1, 0, 1, 0, -1, 1, 0]), 2, torch.ones(7, 1), positions)
    assert report["position_nmi"] is None and "position_cells" not in report
    # a side file shorter than its episode in the cache belongs to another episode
    episode = {"image": np.zeros((3, 1)), "success": np.zeros(3, np.float32)}
    write_hidden(hidden_path(tmp_path, 0), episode, scene="s", positions=np.zeros((3, 2)), keys=TARGET_HIDDEN_KEYS)
    with pytest.raises(ValueError, match=r"has 3 rows but its episode ep_000000\.npz has 4 frames .*re-collect"):
        hidden_target_positions(tmp_path, ["ep_000000.npz", "ep_000001.npz"], [0, 4], 7)
