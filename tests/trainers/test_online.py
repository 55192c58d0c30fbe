"""The online phase: offline pretraining -> online finetuning on another task, exact resume mid-online, the buffer
growing by exactly the collected frames, the BAN and codebook untouched, and DreamerV2 opening no source clips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from veorl_torchrl.config import ConfigError
from veorl_torchrl.data.dataset_dir import episode_path
from veorl_torchrl.data.episodes import read_episode
from veorl_torchrl.trainers.online import online_phases
from veorl_torchrl.trainers.stages import Phase

ONLINE = ("online.enabled=true", "online.rounds=3", "online.model_updates=2", "online.policy_updates=2")
QUIET = ("eval.record=0", "eval.imagined_video=false", "eval.max_steps=20", "online.max_steps=20")


@pytest.fixture
def config(compose, synthetic):
    def make(run_dir: Path, *extra: str, env: str = "synthetic_reach"):
        return compose(
            f"env={env}",
            "preset=debug",
            "env.image_size=32",
            f"data.target_dir={synthetic['target']}",
            f"data.source_dir={synthetic['source']}",
            f"run_dir={run_dir}",
            *QUIET,
            *extra,
        )

    return make


def _modules(run_dir: Path) -> dict:
    return torch.load(run_dir / "checkpoint.pt", weights_only=True)["modules"]


def test_online_phases_interleave_rounds_and_mark_their_starts():
    phases, starts = online_phases(3, 5, 7)
    assert phases == [Phase("world_model", 5), Phase("policy", 7)] * 3 and starts == [0, 2, 4]
    phases, starts = online_phases(2, 0, 4)  # no world-model finetuning: each round is its policy phase
    assert phases == [Phase("policy", 4)] * 2 and starts == [0, 1]


def test_offline_pretraining_then_online_finetuning_on_another_task(config, tmp_path):
    from veorl_torchrl.trainers.run import train

    pretrained = tmp_path / "pretrained"
    assert train(config(pretrained))["status"] == "finished"  # offline, on synthetic/reach
    before = _modules(pretrained)

    finetuned = tmp_path / "finetuned"
    offline_off = ("schedule.ban_updates=0", "schedule.world_model_updates=0", "schedule.policy_updates=0")
    metrics = train(
        config(finetuned, *ONLINE, *offline_off, f"init.from_run={pretrained}", env="synthetic_reach_sparse")
    )
    assert metrics["status"] == "finished" and metrics["env"] == "synthetic/reach-sparse"
    assert metrics["stage_updates"] == {"ban": 0, "world_model": 6, "policy": 6}
    assert any(note.startswith("loaded ") and str(pretrained) in note for note in metrics["notes"])
    online = metrics["online"]
    assert online["episodes"] == 3 and online["env_steps"] == sum(online["lengths"]) == 60
    # every episode is on disk, in the episode layout, with the steps the record says
    for k, length in enumerate(online["lengths"]):
        episode = read_episode(episode_path(finetuned / "online", k))
        assert episode["image"].shape == (length + 1, 32, 32, 3) and episode["action"].shape == (length + 1, 2)
        assert not episode["action"][0].any() and episode["is_first"][0] and episode["is_last"][-1]
    assert (finetuned / "online.png").is_file() and metrics["files"]["online_plot"] == "online.png"
    # the finetuned evaluations carry the env steps they were made at (the learning curve's x axis)
    assert [e["env_steps"] for e in metrics["evaluations"]][-1] == 60
    after = _modules(finetuned)
    ban = [k for k in before["world_model"] if k.startswith("ban.")]
    assert ban and all(torch.equal(before["world_model"][k], after["world_model"][k]) for k in ban)  # BAN frozen
    trunk = [k for k in before["world_model"] if k.startswith("trunk.")]
    assert any(not torch.equal(before["world_model"][k], after["world_model"][k]) for k in trunk)  # trunk trained
    assert any(not torch.equal(before["actor"][k], after["actor"][k]) for k in before["actor"])


@pytest.mark.parametrize("fraction", [0.0, 0.5])
def test_resume_mid_online_equals_straight_through(config, tmp_path, fraction):
    from veorl_torchrl.trainers.run import train

    online = (*ONLINE, f"online.online_fraction={fraction}")
    straight = train(config(tmp_path / "straight", *online))
    run_dir = tmp_path / "resumed"
    offline_updates = 12  # preset=debug: 4 + 4 + 4
    stopped = train(config(run_dir, *online, f"stop_after={offline_updates + 5}"))  # inside the second round
    assert stopped["status"] == "stopped"
    assert len(list((run_dir / "online" / "episodes").glob("*.npz"))) == 2  # two rounds started
    resumed = train(config(run_dir, *online))
    assert resumed["resumed_at_update"] == offline_updates + 5
    assert resumed["online"] == straight["online"]
    assert resumed["final_eval"] == straight["final_eval"]
    a, b = _modules(tmp_path / "straight"), _modules(run_dir)
    for name in a:
        for key in a[name]:
            assert torch.equal(a[name][key], b[name][key]), (name, key)


def test_the_buffer_grows_by_exactly_the_collected_frames(config, tmp_path):
    from veorl_torchrl.trainers.build import build_run, check_inputs
    from veorl_torchrl.trainers.online import online_collection
    from veorl_torchrl.trainers.run import eval_env_factory

    cfg = config(tmp_path / "run", *ONLINE)
    run = build_run(cfg, check_inputs(cfg, progress=False))
    offline_rows = run.caches["target"].data.shape[0]
    assert len(run.online_data) == offline_rows
    env = eval_env_factory(cfg)()
    collection = online_collection(cfg, run, env.action_spec.clone(), progress=False)
    env.close()

    class Trainer:  # what the hook reads of a trainer
        records: dict = {}

    collection.trainer = Trainer()
    before = run.online_data.storage[:offline_rows].clone()
    for _ in range(2):
        rows = len(run.online_data)
        info = collection.collect_one()
        assert len(run.online_data) - rows == info["length"] + 1  # its transitions plus the reset frame
    collection.close()
    assert torch.equal(run.online_data.storage[:offline_rows]["pixels"], before["pixels"])  # nothing overwritten
    added = run.online_data.storage[offline_rows : len(run.online_data)]
    first = read_episode(episode_path(tmp_path / "run" / "online", 0))
    n = first["image"].shape[0]
    assert np.array_equal(added["pixels"][:n].permute(0, 2, 3, 1).numpy(), first["image"])
    assert added["is_init"][0] and added["is_init"][n] and not added["is_init"][1:n].any()
    assert (added["episode"][:n] == added["episode"][0]).all() and added["episode"][n] == added["episode"][0] + 1
    sample = run.buffers["target"].sample()  # the target buffer samples the grown storage
    assert sample.shape == (cfg.data.batch_size, cfg.data.batch_length)


def test_dreamerv2_online_opens_no_source_clips(config, tmp_path):
    from veorl_torchrl.trainers.run import train

    cfg = config(tmp_path / "run", *ONLINE, "algorithm=dreamerv2", "data.source_dir=/no/such/source/clips")
    metrics = train(cfg)
    assert metrics["status"] == "finished" and metrics["online"]["episodes"] == 3


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (("algorithm.world_model.cached_labels=true",), r"cached_labels=false"),
        (("online.buffer_start=empty",), r"online\.buffer_start=empty trains only on the online episodes"),
        (("init.from_run=/a", "init.ban_from=/b"), r"set one of them"),
        (("eval.max_steps=null", "online.max_steps=null"), r"set online\.max_steps"),
        (("online.exploration=wild",), r"online\.exploration='wild' is not allowed"),
        (
            (
                "online.buffer_start=empty",
                "schedule.ban_updates=0",
                "schedule.world_model_updates=0",
                "schedule.policy_updates=0",
                "data.batch_length=30",
            ),
            r"at most 21 frames .* shorter than data\.batch_length=30",
        ),
        (("online.workers=2",), r"online\.workers=2 > online\.episodes_per_round=1: .* set online\.workers<=1"),
        (("online.workers=0",), r"online\.workers"),
    ],
)
def test_online_settings_that_cannot_work_are_refused(config, tmp_path, overrides, message):
    with pytest.raises(ConfigError, match=message):
        config(tmp_path / "run", *ONLINE, *overrides)


def test_episodes_rolled_in_two_workers_equal_those_rolled_in_process(config, tmp_path):
    """An episode depends only on the weights and its seed: two worker processes give the same episode files,
    buffer, updates and evaluations as the training process alone (and differ from a run of another seed)."""
    from veorl_torchrl.trainers.run import train

    online = (*ONLINE[:2], "online.rounds=2", "online.episodes_per_round=2", *ONLINE[2:])
    runs = {n: train(config(tmp_path / f"w{n}", *online, f"online.workers={n}")) for n in (1, 2)}
    assert runs[1]["online"] == runs[2]["online"] and runs[1]["final_eval"] == runs[2]["final_eval"]
    assert runs[2]["online"]["episodes"] == 4
    for k in range(4):
        a, b = (read_episode(episode_path(tmp_path / f"w{n}" / "online", k)) for n in (1, 2))
        assert a.keys() == b.keys() and all(np.array_equal(a[key], b[key]) for key in a), k
    first = read_episode(episode_path(tmp_path / "w1" / "online", 0))["action"]
    second = read_episode(episode_path(tmp_path / "w1" / "online", 1))["action"]
    assert not np.array_equal(first, second)  # each episode its own seed
    a, b = _modules(tmp_path / "w1"), _modules(tmp_path / "w2")
    assert all(torch.equal(a[name][key], b[name][key]) for name in a for key in a[name])


def test_a_failing_worker_is_reported_with_its_episode_and_traceback():
    import functools

    from veorl_torchrl.trainers.online import episode_from_rollout, make_online_env
    from veorl_torchrl.trainers.online_workers import EpisodeWorkers

    policy = torch.nn.Linear(2, 2)  # never used: the env cannot be built
    workers = EpisodeWorkers(
        1,
        functools.partial(make_online_env, "synthetic/no-such-task", 32, {}),
        policy,
        build_seed=0,
        exploration="sample",
        max_steps=5,
        to_episode=episode_from_rollout,
    )
    with pytest.raises(RuntimeError, match=r"(?s)online episode 7: worker 0 failed:.*Traceback.*no-such-task"):
        workers.roll([(7, 123)])
    workers.close()  # closing twice is harmless


def _tiny_policy():
    from veorl_torchrl.modules import LatentActor, make_world_model
    from veorl_torchrl.modules.acting_policy import VeoRLActingPolicy

    wm = make_world_model(action_dim=2, image_size=32, cnn_depth=4, deter_dim=8, hidden_dim=8, stoch_dim=4, units=8)
    return VeoRLActingPolicy(wm, LatentActor(wm.trunk.feature_dim, wm.ban.code_dim, 2, units=8))


def test_a_worker_outlives_ctrl_c_a_dead_one_is_named_and_closed_workers_refuse_to_roll():
    """Ctrl-C reaches the whole process group: a worker leaves it to the trainer (which stops at its next update
    boundary) instead of dying. A worker killed between rounds is reported as dead (not as a raw pipe error) and
    the workers are closed; rolling on closed workers is refused (it used to spin forever)."""
    import functools
    import os
    import signal
    import time

    from torchrl.envs import TransformedEnv

    from veorl_torchrl.trainers.online import episode_from_rollout, make_online_env
    from veorl_torchrl.trainers.online_workers import EpisodeWorkers, roll_episode

    policy = _tiny_policy()
    make = functools.partial(make_online_env, "synthetic/reach", 32, {})
    workers = EpisodeWorkers(
        1, make, policy, build_seed=0, exploration="sample", max_steps=7, to_episode=episode_from_rollout
    )
    try:
        ((first, _),) = workers.roll([(0, 5)])
        proc = workers._procs[0]
        os.kill(proc.pid, signal.SIGINT)  # what a Ctrl-C in the terminal sends it
        time.sleep(0.5)
        ((again, length),) = workers.roll([(1, 5)])
        assert proc.is_alive() and length == 7
        env = TransformedEnv(make(0), policy.env_transforms())
        here = episode_from_rollout(roll_episode(env, policy, 5, exploration="sample", max_steps=7))
        env.close()
        assert all(np.array_equal(first[k], here[k]) and np.array_equal(again[k], here[k]) for k in here)
        os.kill(proc.pid, signal.SIGKILL)
        proc.join(timeout=10)
        with pytest.raises(RuntimeError, match=r"online episodes: worker 0 died \(exit code -9\)"):
            workers.roll([(2, 6)])
        assert not workers._procs  # closed by the failed roll
        with pytest.raises(RuntimeError, match="the workers are closed"):
            workers.roll([(3, 7)])
    finally:
        workers.close()


def test_an_episode_forks_and_seeds_the_cuda_generators_when_cuda_is_in_use(monkeypatch):
    """A GPU policy samples from the CUDA generators: they are seeded per episode and restored after it, as the
    CPU one is, so the training process's CUDA stream does not depend on online.workers (checked with stand-ins:
    the CPU build has no CUDA)."""
    import contextlib

    from veorl_torchrl.trainers import online_workers

    calls = []

    @contextlib.contextmanager
    def fork_rng(devices):
        calls.append(("fork", list(devices)))
        yield

    class Env:
        def set_seed(self, seed):
            calls.append(("env", seed))

        def rollout(self, *args, **kwargs):
            return "rollout"

    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    monkeypatch.setattr(torch.cuda, "manual_seed_all", lambda seed: calls.append(("cuda seed", seed)))
    monkeypatch.setattr(torch.random, "fork_rng", fork_rng)
    cpu = torch.get_rng_state()
    try:
        assert online_workers.roll_episode(Env(), None, 9, exploration="sample", max_steps=3) == "rollout"
    finally:
        torch.set_rng_state(cpu)  # the stand-in fork_rng did not restore it
    assert calls == [("env", 9), ("fork", [0, 1]), ("cuda seed", 9)]


def test_a_round_resumed_mid_collection_collects_only_the_rest_of_it(tmp_path):
    """A second Ctrl-C during a round's collection writes a checkpoint with part of the round kept: the resumed
    round collects the rest (not a whole round more) and does not evaluate again."""
    import functools
    from types import SimpleNamespace

    from veorl_torchrl.trainers.online import OnlineCollection, make_online_env

    evaluated = []
    collection = OnlineCollection(
        functools.partial(make_online_env, "synthetic/reach", 32, {}),
        _tiny_policy(),
        SimpleNamespace(append=lambda episode: None, appended=0),
        tmp_path / "online",
        round_starts=[0, 2],
        episodes_per_round=2,
        max_steps=7,
        seed=3,
        evaluate=lambda: evaluated.append(collection.state["env_steps"]),
        eval_interval_steps=1,
        progress=None,
    )
    collection.trainer = SimpleNamespace(records={}, phase_index=0)
    collection.collect(1)  # what the checkpoint of the interrupted first round holds
    collection.before_stage(Phase("world_model", 1))
    assert collection.state["episodes"] == 2 and evaluated == []
    collection.trainer.phase_index = 2  # the next round: evaluated (due), then its two episodes
    collection.before_stage(Phase("world_model", 1))
    assert collection.state["episodes"] == 4 and evaluated == [14]
    collection.close()


def test_a_pretrained_run_of_other_sizes_is_refused_naming_the_entry(config, tmp_path):
    from veorl_torchrl.trainers.run import train

    pretrained = tmp_path / "pretrained"
    assert train(config(pretrained, "stop_after=1"))["status"] == "stopped"
    with pytest.raises(ConfigError, match=r"init\.from_run=.*world_model\..* has shape .* there and shape .* here"):
        train(config(tmp_path / "other", *ONLINE, "model.deter_dim=24", f"init.from_run={pretrained}"))
    with pytest.raises(FileNotFoundError, match=r"init\.from_run='/no/such/run': no checkpoint there"):
        train(config(tmp_path / "missing", *ONLINE, "init.from_run=/no/such/run"))


def test_exploration_noise_changes_the_action_and_is_refused_out_of_range():
    from veorl_torchrl.modules import LatentActor, make_world_model
    from veorl_torchrl.modules.acting_policy import VeoRLActingPolicy

    wm = make_world_model(action_dim=2, image_size=32, cnn_depth=4, deter_dim=8, hidden_dim=8, stoch_dim=4, units=8)
    actor = LatentActor(wm.trunk.feature_dim, wm.ban.code_dim, 2, units=8)
    td = VeoRLActingPolicy(wm, actor).initial_state([5])
    td["pixels"] = torch.zeros(5, 3, 32, 32, dtype=torch.uint8)
    td["is_init"] = torch.ones(5, 1, dtype=torch.bool)
    torch.manual_seed(0)
    plain = VeoRLActingPolicy(wm, actor, deterministic=True)(td.clone())["action"]
    noisy = VeoRLActingPolicy(wm, actor, deterministic=True, noise=0.5)(td.clone())
    assert not torch.allclose(noisy["action"], plain)
    assert torch.equal(noisy["next", "veorl_state", "prev_action"], noisy["action"])  # the model sees what was done
    with pytest.raises(ValueError, match="noise=-1"):
        VeoRLActingPolicy(wm, actor, noise=-1.0)


def test_collection_records_episodes_shows_env_steps_on_the_bar_and_leaves_the_torch_rng_alone(tmp_path):
    import functools
    from types import SimpleNamespace

    from veorl_torchrl.modules import LatentActor, make_world_model
    from veorl_torchrl.modules.acting_policy import VeoRLActingPolicy
    from veorl_torchrl.trainers.online import OnlineCollection, make_online_env

    wm = make_world_model(action_dim=2, image_size=32, cnn_depth=4, deter_dim=8, hidden_dim=8, stoch_dim=4, units=8)
    actor = LatentActor(wm.trunk.feature_dim, wm.ban.code_dim, 2, units=8)
    appended = []
    data = SimpleNamespace(append=appended.append, appended=0)
    collection = OnlineCollection(
        functools.partial(make_online_env, "synthetic/reach", 32, {}),
        VeoRLActingPolicy(wm, actor),
        data,
        tmp_path / "online",
        round_starts=[0],
        max_steps=7,
        seed=3,
        progress=None,
    )
    collection.trainer = SimpleNamespace(records={}, _pbar_str={})
    torch.manual_seed(11)
    before = torch.get_rng_state()
    done = collection.collect(2)
    assert torch.equal(torch.get_rng_state(), before)  # each episode draws from its own seeded generator
    state = collection.state
    assert state["episodes"] == 2 and state["lengths"] == [d["length"] for d in done] == [7, 7]
    assert collection.trainer._pbar_str == {"env_steps": 14, "ep_return": done[-1]["return"]}
    assert len(appended) == 2 and all(episode_path(tmp_path / "online", k).is_file() for k in (0, 1))
    collection.close()


def test_balanced_sampling_draws_its_share_from_the_online_episodes_once_one_fits():
    from veorl_torchrl.data.online_buffer import GrowingTargetData, MixedView

    def episode(steps: int, value: int) -> dict:
        rows = steps + 1
        return {
            "image": np.full((rows, 8, 8, 3), value, np.uint8),
            "is_first": np.arange(rows) == 0,
            "action": np.zeros((rows, 2), np.float32),
            "reward": np.zeros(rows, np.float32),
            "discount": np.ones(rows, np.float32),
        }

    offline = GrowingTargetData(1000)
    for _ in range(5):
        offline.append(episode(30, 1))
    data = GrowingTargetData(1000, offline.storage[: len(offline)], online_fraction=0.25)
    view = data.view(8, 10, torch.Generator().manual_seed(0), torch.Generator().manual_seed(1))
    assert isinstance(view, MixedView) and view.online_slices == 2
    assert (view.sample()["pixels"] == 1).all()  # no online episode yet: every slice from all rows
    data.append(episode(5, 7))  # too short for a slice of 10: still none from it
    assert (view.sample()["episode"] < 5).all()
    data.append(episode(20, 9))
    rest = set()
    for _ in range(5):
        sample = view.sample()
        assert sample.shape == (8, 10)
        assert (sample["pixels"][-2:] == 9).all()  # the last 2 slices: the long online episode
        rest |= set(sample["episode"][:-2, 0].tolist())
    assert rest <= {0, 1, 2, 3, 4, 6} and rest & {0, 1, 2, 3, 4}  # the others from every row long enough
    with pytest.raises(ValueError, match="online_fraction=1.0"):
        GrowingTargetData(10, online_fraction=1.0)
