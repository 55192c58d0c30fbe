"""Latent-behaviour analysis: codebook usage, NMI, constant-code chunks, dataset labelling and the written report."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from veorl_torchrl.analysis import (
    LatentLabels,
    analyze,
    analyze_run,
    cluster_actions,
    codebook_usage,
    constant_chunks,
    label_dataset,
    normalized_mutual_information,
    tsne_2d,
)
from veorl_torchrl.analysis.intrinsic_report import FIGURE_FILE as INTRINSIC_FIGURE
from veorl_torchrl.analysis.latent_behaviors import FIGURE_FILE, STAGE1_FIGURE_FILE, SUMMARY_FILE
from veorl_torchrl.config import as_dict, to_train_config
from veorl_torchrl.data import keys
from veorl_torchrl.data.dataset_dir import episode_path
from veorl_torchrl.data.episodes import write_episode
from veorl_torchrl.data.hidden_side_files import TARGET_HIDDEN_KEYS, hidden_path, write_hidden
from veorl_torchrl.testing import TINY_WORLD_MODEL, source_batch, target_batch, tiny_world_model
from veorl_torchrl.trainers.build import build_run, check_inputs
from veorl_torchrl.trainers.checkpoint import save_checkpoint
from veorl_torchrl.trainers.report import write_history_csv

SIZE = 32
LENGTHS = (9, 1, 14, 6)  # a one-frame episode has no transition
SUMMARY_KEYS = {
    "seed",
    "num_codes",
    "chunk_length",
    "target",
    "source",
    "num_chunks",
    "chunk_codes_in_use",
    "k",
    "nmi",
    "tsne_points",
    "tsne_perplexity",
    "examples",
    "files",
}
USAGE_KEYS = {"transitions", "counts", "fraction", "codes_in_use", "perplexity"}


def flat_episodes(lengths, *, seed: int, source: bool = False) -> TensorDict:
    """Episodes of the synthetic world concatenated into one flat frame TensorDict, as a dataset cache holds."""
    parts = []
    for i, length in enumerate(lengths):
        make = source_batch if source else target_batch
        td = make(1, length, image_size=SIZE, seed=seed + i).reshape(-1)
        td["episode"] = torch.full((length,), i, dtype=torch.int64)
        parts.append(td)
    return torch.cat(parts)


@pytest.fixture(scope="module")
def world_model():
    with torch.random.fork_rng():
        torch.manual_seed(0)
        return tiny_world_model(action_dim=2)


@pytest.fixture(scope="module")
def dataset() -> TensorDict:
    return flat_episodes(LENGTHS, seed=10)


def hand_labels(codes, episodes, action_dim: int = 2) -> LatentLabels:
    """Labels of consecutive frames (one transition per frame after each episode's first); action i = (i, -i)."""
    nxt, episode = [], []
    frame = 0
    for e, count in enumerate(episodes):
        frame += 1  # the episode's first frame starts no transition
        nxt += list(range(frame, frame + count))
        episode += [e] * count
        frame += count
    num = len(codes)
    assert len(nxt) == num
    steps = torch.arange(num, dtype=torch.float32)
    action = torch.stack([steps, -steps], 1)[:, :action_dim]
    nxt = torch.tensor(nxt)
    return LatentLabels(
        index=torch.tensor(codes),
        prev=nxt - 1,
        next=nxt,
        action=action,
        episode=torch.tensor(episode),
        num_codes=5,
    )


# ------------------------------------------------------------------------------------------ codebook usage


def test_codebook_usage_by_hand():
    usage = codebook_usage(torch.tensor([0, 0, 1, 3]), 4)
    assert usage["counts"] == [2, 1, 0, 1]
    assert usage["fraction"] == [0.5, 0.25, 0.0, 0.25]
    assert usage["codes_in_use"] == 3
    # H = 0.5 ln 2 + 2 * 0.25 ln 4 = 1.5 ln 2, so the perplexity is 2 ** 1.5.
    assert usage["perplexity"] == pytest.approx(2**1.5)
    uniform = codebook_usage(np.arange(6).repeat(3), 8)
    assert uniform["codes_in_use"] == 6 and uniform["perplexity"] == pytest.approx(6.0)
    assert codebook_usage([2, 2, 2], 3)["perplexity"] == pytest.approx(1.0)


def test_codebook_usage_rejects_bad_input():
    with pytest.raises(ValueError, match=r"outside \[0, 3\].*num_codes"):
        codebook_usage([0, 4], 4)
    with pytest.raises(ValueError, match="index is empty"):
        codebook_usage(torch.zeros(0, dtype=torch.int64), 4)
    with pytest.raises(ValueError, match="num_codes=0"):
        codebook_usage([0], 0)


# ------------------------------------------------------------------------------------------ NMI and k-means


def test_nmi_of_identical_labelings_is_one_whatever_the_names():
    codes = np.array([0, 0, 1, 1, 2, 2, 2])
    assert normalized_mutual_information(codes, codes) == pytest.approx(1.0)
    assert normalized_mutual_information(codes, np.array([7, 7, 3, 3, 9, 9, 9])) == pytest.approx(1.0)
    assert normalized_mutual_information([4, 4], [1, 1]) == 1.0  # one class each (sklearn's convention)


def test_nmi_of_independent_labelings_is_zero():
    # Every (code, cluster) pair occurs once: the joint is the product of the marginals.
    assert normalized_mutual_information([0, 0, 1, 1], [0, 1, 0, 1]) == 0.0
    rng = np.random.default_rng(0)
    assert normalized_mutual_information(rng.integers(0, 4, 20000), rng.integers(0, 5, 20000)) < 1e-3


def test_nmi_of_a_small_table_by_hand():
    # Contingency table (codes x clusters): [[2, 0], [1, 1]] over N = 4.
    codes, clusters = [0, 0, 1, 1], [0, 0, 0, 1]
    mutual = 0.5 * math.log(4 / 3) + 0.25 * math.log(2 / 3) + 0.25 * math.log(2)
    h_codes = math.log(2)
    h_clusters = -(0.75 * math.log(0.75) + 0.25 * math.log(0.25))
    expected = mutual / ((h_codes + h_clusters) / 2)
    assert expected == pytest.approx(0.34372, abs=1e-5)
    assert normalized_mutual_information(codes, clusters) == pytest.approx(expected, rel=1e-12)
    assert normalized_mutual_information(clusters, codes) == pytest.approx(expected, rel=1e-12)  # symmetric


def test_nmi_agrees_with_sklearn():
    metrics = pytest.importorskip("sklearn.metrics")
    rng = np.random.default_rng(1)
    for _ in range(5):
        u = rng.integers(0, 6, 200)
        v = np.where(rng.random(200) < 0.6, u, rng.integers(0, 4, 200))
        assert normalized_mutual_information(u, v) == pytest.approx(metrics.normalized_mutual_info_score(u, v))


def test_nmi_rejects_mismatched_lengths():
    with pytest.raises(ValueError, match="codes has 3 items but clusters has 2"):
        normalized_mutual_information([0, 1, 2], [0, 1])


def test_kmeans_finds_separated_groups_and_is_seeded():
    rng = np.random.default_rng(0)
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    truth = np.repeat(np.arange(3), 40)
    points = centres[truth] + 0.3 * rng.standard_normal((120, 2))
    clusters = cluster_actions(points, 3, seed=0)
    assert clusters.dtype == np.int64 and clusters.shape == (120,)
    assert normalized_mutual_information(truth, clusters) == pytest.approx(1.0)
    assert np.array_equal(clusters, cluster_actions(torch.from_numpy(points), 3, seed=0))
    with pytest.raises(ValueError, match=r"k=121; expected an int in \[1, 120\]"):
        cluster_actions(points, 121)


# ------------------------------------------------------------------------------------------ constant chunks


def test_constant_chunks_by_hand_respects_episode_boundaries():
    # Episode 0: six transitions, episode 1: five. The tail 0, 0 of episode 0 and the head 0, 0, 0 of episode 1
    # would form a run of length 5 if the boundary were ignored.
    codes = [1, 1, 1, 1, 0, 0] + [0, 0, 0, 2, 2]
    labels = hand_labels(codes, episodes=[6, 5])
    chunks, code = constant_chunks(labels, length=3)
    # Runs: [1 x4] (0..3) -> one chunk at 0; [0 x2] (4, 5) -> none; [0 x3] (6..8) -> one at 6; [2 x2] -> none.
    assert code.tolist() == [1, 0]
    assert chunks.shape == (2, 6)
    assert chunks.tolist() == [[0, 0, 1, -1, 2, -2], [6, -6, 7, -7, 8, -8]]
    # Length 2: non-overlapping left to right -> (0, 1), (2, 3), (4, 5), (6, 7), (9, 10).
    chunks2, code2 = constant_chunks(labels, length=2)
    assert code2.tolist() == [1, 1, 0, 0, 2]
    assert chunks2[:, 0].tolist() == [0, 2, 4, 6, 9]
    assert constant_chunks(labels, length=5)[1].numel() == 0
    assert constant_chunks(labels, length=1)[1].tolist() == codes


def test_constant_chunks_needs_actions_and_a_positive_length():
    labels = hand_labels([0, 0], episodes=[2])
    with pytest.raises(ValueError, match="length=0"):
        constant_chunks(labels, length=0)
    action_free = LatentLabels(labels.index, labels.prev, labels.next, None, labels.episode, 5)
    with pytest.raises(ValueError, match="no actions"):
        constant_chunks(action_free, length=2)


# ------------------------------------------------------------------------------------------ labelling


def test_label_dataset_labels_every_transition_inside_an_episode(world_model, dataset):
    world_model.train()
    labels = label_dataset(world_model, dataset, batch_frames=4, progress=False)
    assert world_model.training  # its mode is restored
    num = sum(length - 1 for length in LENGTHS)
    assert len(labels) == num
    for name in ("index", "prev", "next", "episode"):
        assert getattr(labels, name).shape == (num,) and getattr(labels, name).dtype == torch.int64
    assert labels.action.shape == (num, 2)
    assert labels.num_codes == TINY_WORLD_MODEL["num_codes"]
    assert ((labels.index >= 0) & (labels.index < labels.num_codes)).all()
    # No transition crosses an episode start.
    assert torch.equal(labels.next, labels.prev + 1)
    assert not dataset[keys.IS_INIT][labels.next].any()
    assert torch.equal(dataset["episode"][labels.prev], dataset["episode"][labels.next])
    assert torch.equal(labels.episode, dataset["episode"][labels.next])
    # DreamerV2 layout: the action that led to frame t is row t.
    assert torch.equal(labels.action, dataset[keys.ACTION][labels.next])

    # Chunked labelling is unchunked labelling, and both are the BAN's labels of each episode.
    whole = label_dataset(world_model, dataset, batch_frames=10_000, progress=False)
    assert torch.equal(labels.index, whole.index) and torch.equal(labels.next, whole.next)
    start, expected = 0, []
    with torch.no_grad():
        for length in LENGTHS:
            pixels = dataset[keys.PIXELS][start : start + length]
            if length > 1:
                expected.append(world_model.ban.label(world_model.ban_encoder(pixels)[None])[0])
            start += length
    assert torch.equal(labels.index, torch.cat(expected))

    # Without an episode key the episodes are counted from is_init.
    counted = label_dataset(world_model, dataset.exclude("episode"), batch_frames=7, progress=False)
    assert torch.equal(counted.index, labels.index) and torch.equal(counted.episode, labels.episode)


def test_label_dataset_of_action_free_clips(world_model):
    clips = flat_episodes((5, 7), seed=3, source=True)
    labels = label_dataset(world_model, clips, batch_frames=3, progress=False)
    assert labels.action is None and len(labels) == 10


def test_label_dataset_rejects_bad_input(world_model, dataset):
    with pytest.raises(ValueError, match="batch_frames=0"):
        label_dataset(world_model, dataset, batch_frames=0)
    with pytest.raises(ValueError, match="flat TensorDict"):
        label_dataset(world_model, target_batch(2, 4, image_size=SIZE, seed=0))
    with pytest.raises(KeyError, match="no \\['pixels'\\]"):
        label_dataset(world_model, dataset.exclude(keys.PIXELS))


# ------------------------------------------------------------------------------------------ t-SNE and report


def test_tsne_subsamples_with_the_seed():
    pytest.importorskip("sklearn")
    x = np.random.default_rng(0).standard_normal((40, 3))
    points, rows = tsne_2d(x, seed=1, max_points=12)
    assert points.shape == (12, 2) and rows.shape == (12,)
    assert np.all(np.diff(rows) > 0) and rows.max() < 40
    again, rows_again = tsne_2d(x, seed=1, max_points=12)
    assert np.array_equal(rows, rows_again) and np.allclose(points, again)


def test_tsne_without_sklearn_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "sklearn.manifold", None)  # makes the import fail
    with pytest.raises(ModuleNotFoundError, match="pip install scikit-learn"):
        tsne_2d(np.zeros((10, 2)))


def test_analyze_writes_the_figure_and_the_summary(world_model, dataset, tmp_path):
    pytest.importorskip("sklearn")
    source = flat_episodes((8, 6), seed=20, source=True)
    out = tmp_path / "report"
    summary = analyze(world_model, dataset, source, out_dir=out, seed=3, chunk_length=2, max_points=40, progress=False)
    assert sorted(p.name for p in out.iterdir()) == sorted([FIGURE_FILE, SUMMARY_FILE])  # no temporary file left
    assert (out / FIGURE_FILE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    written = json.loads((out / SUMMARY_FILE).read_text())
    assert written == json.loads(json.dumps(summary))
    assert set(written) == SUMMARY_KEYS
    assert set(written["target"]) == USAGE_KEYS and set(written["source"]) == USAGE_KEYS
    assert written["target"]["transitions"] == sum(length - 1 for length in LENGTHS)
    assert written["source"]["transitions"] == 12
    assert sum(written["target"]["counts"]) == written["target"]["transitions"]
    assert written["seed"] == 3 and written["chunk_length"] == 2 and written["num_codes"] == 5
    labels = label_dataset(world_model, dataset, progress=False)
    _, code = constant_chunks(labels, 2)
    assert written["num_chunks"] == len(code) > 0
    assert written["k"] == written["chunk_codes_in_use"] == len(set(code.tolist()))
    assert 0.0 <= written["nmi"] <= 1.0
    assert written["tsne_points"] == min(40, len(code))
    assert len(written["examples"]["codes"]) <= 6
    for row in written["examples"]["target"]:
        assert len(row) <= 3 and all(nxt == prev + 1 for prev, nxt in row)


def test_analyze_without_a_constant_chunk_suggests_a_shorter_chunk(world_model, dataset, tmp_path):
    shorter = r"no chunk of 50 .*shorter chunk length: --chunk-length \d+ \(veorl analyze\) or chunk_length=\d+"
    with pytest.raises(ValueError, match=shorter):
        analyze(world_model, dataset, out_dir=tmp_path, chunk_length=50, progress=False)
    with pytest.raises(KeyError, match="no 'action' key"):
        analyze(world_model, dataset.exclude(keys.ACTION), out_dir=tmp_path, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_analyze_run_needs_a_checkpoint(tmp_path):
    (tmp_path / "notes.txt").write_text("")
    with pytest.raises(FileNotFoundError, match=r"has no checkpoint\.pt \(it holds \['notes\.txt'\]\)"):
        analyze_run(tmp_path)


def _write_dataset(root, data: TensorDict, *, source: bool) -> None:
    for i in range(int(data["episode"].max()) + 1):
        rows = data[data["episode"] == i]
        episode = {"image": rows[keys.PIXELS].permute(0, 2, 3, 1).numpy()}
        if source:
            episode["is_first"] = rows[keys.IS_INIT].numpy()
        else:
            episode["action"] = rows[keys.ACTION].numpy()
            episode["reward"] = rows[keys.REWARD].numpy()
        write_episode(episode_path(root, i), episode, source=source)


def _tiny_run(tmp_path, algorithm: dict | None = None, *, stage1_labels: bool = True):
    """A run folder with a checkpoint over small written datasets; every transition is nearest to code 4 with the
    saved weights, and the stored stage-1 labels (``ban_labels``) are code 2 on the target, 3 on the source."""
    target, source = flat_episodes((12, 10, 12), seed=30), flat_episodes((10, 10), seed=40, source=True)
    _write_dataset(tmp_path / "target", target, source=False)
    _write_dataset(tmp_path / "source", source, source=True)
    model = {k: v for k, v in TINY_WORLD_MODEL.items() if k != "image_size"}
    cfg = to_train_config(
        {
            "env": {"image_size": SIZE},
            "data": {
                "target_dir": str(tmp_path / "target"),
                "source_dir": str(tmp_path / "source"),
                "batch_size": 2,
                "batch_length": 8,
                "window_length": None,
                "source_length": 8,
            },
            "model": model,
            "run_dir": str(tmp_path / "run"),
            **({"algorithm": algorithm} if algorithm is not None else {}),
        }
    )
    caches = check_inputs(cfg, progress=False)
    weights = build_run(cfg, caches).world_model.state_dict()
    weights["ban.quantizer.codebook"][:4] = 1e3  # every transition is nearest to code 4 with these weights
    weights["ban.quantizer.codebook"][4] = 0.0
    modules = {"world_model": weights}
    if stage1_labels:  # labels cached at the stage hand-over (BanLabelCache)
        modules["ban_labels"] = {
            name: torch.where(caches[name].data[keys.IS_INIT], -1, code).to(torch.int16)
            for name, code in (("target", 2), ("source", 3))
            if name in caches
        }
    save_checkpoint(tmp_path / "run" / "checkpoint.pt", {"modules": modules}, as_dict(cfg))
    return tmp_path / "run"


def test_analyze_run_rebuilds_the_run_and_loads_the_world_model(tmp_path):
    pytest.importorskip("sklearn")
    _tiny_run(tmp_path)
    summary = analyze_run(tmp_path / "run", seed=1, chunk_length=2, max_points=30, progress=False)
    assert (tmp_path / "run" / FIGURE_FILE).is_file() and (tmp_path / "run" / SUMMARY_FILE).is_file()
    assert summary["target"]["counts"] == [0, 0, 0, 0, 31]  # 11 + 9 + 11 transitions, labelled by the saved weights
    assert summary["source"]["counts"] == [0, 0, 0, 0, 18]
    assert summary["num_chunks"] == 5 + 4 + 5 and summary["k"] == 1 and summary["seed"] == 1
    truth = summary["truth"]
    assert truth["target"]["final"]["codes_in_use"] == 1 and truth["target"]["final"]["transitions"] == 31
    assert truth["target"]["stage1"]["transitions"] == 31 and truth["target"]["stage1"]["action_nmi"] == 0.0
    assert truth["source"]["missing_side_files"] == 2  # these clips were written without hidden side files
    assert truth["source"]["stage1"]["action_nmi"] is None and truth["source"]["stage1"]["perplexity"] == 1.0
    # the target set too (as one collected before target side files existed): no position NMI, all missing
    assert truth["target"]["missing_side_files"] == 3 and truth["target"]["final"]["position_nmi"] is None
    assert json.loads((tmp_path / "run" / SUMMARY_FILE).read_text())["truth"] == truth
    # the latent figure of the BAN as stage 1 left it, from the stored labels
    assert summary["files"]["figure_stage1"] == str(tmp_path / "run" / STAGE1_FIGURE_FILE)
    assert (tmp_path / "run" / STAGE1_FIGURE_FILE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert summary["stage1"]["target"]["counts"] == [0, 0, 31, 0, 0] and summary["stage1"]["k"] == 1
    assert summary["stage1"]["source"]["counts"] == [0, 0, 0, 18, 0]
    # the intrinsic reward's action dependence from 32 target sequences, the 8 compass directions of the 2-D box
    intrinsic = summary["intrinsic"]
    assert intrinsic["actions"] == "compass" and len(intrinsic["candidate_actions"]) == 8
    assert intrinsic["starts"] == 32 and intrinsic["sequence_length"] == 8 and intrinsic["rollout_states"] == "sample"
    assert intrinsic["sample"]["reduce"] == "sample" and intrinsic["sample"]["samples"] == 8
    assert intrinsic["sample"]["starts"] == 32 == intrinsic["mean"]["starts"] and intrinsic["mean"]["actions"] == 8
    assert intrinsic["sample"]["sample_variance"] > 0 and intrinsic["mean"]["sample_variance"] == 0.0
    assert intrinsic["mean"]["action_variance"] > 0
    assert (tmp_path / "run" / INTRINSIC_FIGURE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert summary["files"]["intrinsic"] == str(tmp_path / "run" / INTRINSIC_FIGURE)
    assert summary["instruments"] == {"missing": "history.csv"} and "instruments" not in summary["files"]

    # target side files (as veorl collect writes them) for two of the three episodes give the target a position NMI
    for index, frames in ((0, 12), (1, 10)):
        walk = np.stack([np.arange(frames, dtype=np.float32), np.zeros(frames, np.float32)], -1)
        episode = {"image": np.zeros((frames, 1)), "success": np.zeros(frames, np.float32)}
        write_hidden(
            hidden_path(tmp_path / "target", index), episode, scene="t", positions=walk, keys=TARGET_HIDDEN_KEYS
        )
    again = analyze_run(tmp_path / "run", out_dir=tmp_path / "again", seed=1, chunk_length=2, progress=False)
    target = again["truth"]["target"]
    assert target["missing_side_files"] == 1 and target["final"]["position_cells"] == 4
    assert target["final"]["position_nmi"] == 0.0 == target["stage1"]["position_nmi"]  # one code: no information
    assert again["truth"]["source"] == truth["source"] and again["target"]["counts"] == summary["target"]["counts"]
    assert again["intrinsic"] == intrinsic  # seeded: the same sequences, actions and draws


def test_analyze_run_of_a_baseline_skips_the_intrinsic_reward_and_reads_the_history(tmp_path):
    pytest.importorskip("sklearn")
    dreamer = {
        "name": "dreamerv2",
        "behavior": {"plan_stream": "none", "use_latent": False, "omega": 0.0},
        "world_model": {"use_source": False, "mmd_weight": 0.0},
        "ban": {"mmd_weight": 0.0},
    }
    run_dir = _tiny_run(tmp_path, dreamer, stage1_labels=False)
    rows = [{"update": 5, "stage": "world_model", "world_model/trunk_kl": 4.0}, {"update": 9, "stage": "policy"}]
    write_history_csv(rows, run_dir / "history.csv")
    summary = analyze_run(run_dir, out_dir=tmp_path / "out", seed=1, chunk_length=2, progress=False)
    assert "stage1" not in summary and "figure_stage1" not in summary["files"]
    assert not (tmp_path / "out" / STAGE1_FIGURE_FILE).exists() and summary["source"] is None
    assert "dreamerv2" in summary["intrinsic"]["skipped"] and "intrinsic" not in summary["files"]
    instruments = summary["instruments"]
    assert instruments["trunk_kl_over_free_nats"] == {"free_nats": 1.0, "first": 4.0, "last": 4.0}
    assert instruments["imagined_vs_real"] == {"missing": "metrics.json"}
    assert (tmp_path / "out" / "instruments.png").is_file() and summary["files"]["instruments"].endswith(".png")
    assert json.loads((tmp_path / "out" / SUMMARY_FILE).read_text())["intrinsic"] == summary["intrinsic"]
