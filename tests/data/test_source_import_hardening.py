"""Hardened import of action-free source videos (issue 18): frame-size changes, the length options on every
loader, config errors, symlink loops, files that are not npz archives, and value-range hints for float frames."""

from __future__ import annotations

import dataclasses
import inspect
import json
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from veorl_torchrl.cli import main
from veorl_torchrl.collection.source_set import SourceSetConfig, import_videos
from veorl_torchrl.config import ConfigError
from veorl_torchrl.data.load_report import LoadReport
from veorl_torchrl.data.video import (
    LOADERS,
    ClipLoader,
    ImageFolderLoader,
    NpzClipLoader,
    VideoFolderLoader,
    open_video_source,
    validate_frames,
)
from veorl_torchrl.data.video import video_folder as video_folder_module
from veorl_torchrl.data.video.registry import SHARED_OPTIONS, loader_options

MIXED = "mixed frame sizes"
LOOP = "symlink loop"


def write_frames(folder: Path, sizes: list[tuple[int, int]]) -> None:
    """One PNG per ``(width, height)`` in ``sizes``, named ``f0.png``, ``f1.png``, ..., a bar moving right."""
    folder.mkdir(parents=True, exist_ok=True)
    for t, (width, height) in enumerate(sizes):
        image = np.full((height, width, 3), 30, dtype=np.uint8)
        image[:, 4 * t : 4 * t + 6, 1] = 255
        Image.fromarray(image).save(folder / f"f{t}.png")


def write_npz(path: Path, frames: int, side: int = 16) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, image=np.full((frames, side, side, 3), 100, dtype=np.uint8))


# ----------------------------------------------------------------------------- 1. frames of different sizes
@pytest.fixture
def mixed_root(tmp_path) -> Path:
    root = tmp_path / "frames"
    write_frames(root / "mixed", [(64, 64)] * 3 + [(80, 60)] * 3)
    write_frames(root / "same", [(64, 64)] * 6)
    return root


def test_mixed_frame_sizes_skip_the_trajectory_by_default_naming_sizes_and_first_frame(mixed_root):
    loader = ImageFolderLoader(mixed_root, image_size=32)
    clips = loader.load_all()
    assert [Path(c.origin).name for c in clips] == ["same"]
    report = loader.report
    assert report.read == 1 and report.num_skipped == 1
    assert report.skipped[MIXED] == [
        "mixed (frame sizes (width x height) 64x64 then 80x60; first change at frame 3 (f3.png))"
    ]
    assert "on_size_change" in report.fixes[MIXED] and "'split'" in report.fixes[MIXED]


def test_frame_stride_reports_the_raw_index_of_the_first_kept_frame_of_another_size(mixed_root):
    loader = ImageFolderLoader(mixed_root, image_size=32, frame_stride=2)  # keeps f0, f2, f4
    loader.load_all()
    (entry,) = loader.report.skipped[MIXED]
    assert entry.endswith("first change at frame 4 (f4.png))")


def test_resize_policy_keeps_the_trajectory_and_says_so(mixed_root):
    loader = ImageFolderLoader(mixed_root, image_size=32, on_size_change="resize")
    clips = loader.load_all()
    assert sorted(len(c) for c in clips) == [6, 6] and loader.report.num_skipped == 0
    ((reason, names),) = loader.report.notes.items()
    assert "on_size_change='resize'" in reason
    assert names == ["mixed (frame sizes (width x height) 64x64 then 80x60; first change at frame 3 (f3.png))"]


def test_split_policy_cuts_at_the_change_and_applies_min_length_to_each_piece(mixed_root):
    loader = ImageFolderLoader(mixed_root, image_size=32, on_size_change="split")
    clips = {Path(c.origin).name: c for c in loader.load_all()}
    assert sorted(clips) == ["mixed", "mixed#part001", "same"]
    assert len(clips["mixed"]) == 3 and len(clips["mixed#part001"]) == 3
    assert (clips["mixed"].frames[0] == clips["same"].frames[0]).all()  # the first piece is untouched 64x64 frames
    ((reason, names),) = loader.report.notes.items()
    assert "on_size_change='split'" in reason and names[0].startswith("mixed (2 pieces; ")
    short = ImageFolderLoader(mixed_root, image_size=32, on_size_change="split", min_length=4)
    short.load_all()
    assert short.report.skipped == {"too short (<4 frames)": ["mixed (3 frames)", "mixed#part001 (3 frames)"]}


def test_an_npz_whose_frames_differ_in_size_is_a_named_skip_without_unpickling(tmp_path):
    write_npz(tmp_path / "ok.npz", 4)
    ragged = np.empty(2, dtype=object)
    ragged[0], ragged[1] = np.zeros((8, 8, 3), np.uint8), np.zeros((10, 6, 3), np.uint8)
    np.savez(tmp_path / "ragged.npz", image=ragged)
    loader = NpzClipLoader(tmp_path, image_size=16)
    assert len(loader.load_all()) == 1
    (entry,) = loader.report.skipped["frames stored as an object array"]
    assert entry.startswith("ragged.npz (key 'image' is an object array, e.g. frames of different sizes")
    assert "allow_pickle" not in loader.report.summary()
    assert "resized to one size" in loader.report.fixes["frames stored as an object array"]


class _FakeFrame:
    """Just what ``frame_to_array`` needs of an ``av.VideoFrame``."""

    def __init__(self, width: int, height: int) -> None:
        self.width, self.height = width, height

    def to_image(self) -> Image.Image:
        return Image.new("RGB", (self.width, self.height), (90, 90, 90))


class _FakeReader:
    """A video stream whose resolution changes after 4 frames (PyAV cannot encode one)."""

    fps = 10.0

    def __init__(self, path) -> None:
        self.path = path

    def frames(self):
        for t, size in enumerate([(64, 64)] * 4 + [(80, 60)] * 4):
            yield t / self.fps, _FakeFrame(*size)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass


@pytest.mark.parametrize(("policy", "lengths"), [("skip", [2]), ("split", [2, 2, 2, 2]), ("resize", [2, 2, 2, 2])])
def test_a_video_stream_that_changes_resolution_follows_the_policy(tmp_path, monkeypatch, policy, lengths):
    pytest.importorskip("av")
    monkeypatch.setattr(video_folder_module, "VideoReader", _FakeReader)
    (tmp_path / "v.mp4").write_bytes(b"")
    loader = VideoFolderLoader(tmp_path, image_size=16, max_length=2, on_size_change=policy)
    clips = loader.load_all()
    assert [len(c) for c in clips] == lengths
    if policy == "skip":  # the chunk before the change was already yielded; the report says so
        assert loader.report.skipped[MIXED] == [
            "v.mp4 (frame sizes (width x height) 64x64 then 80x60; first change at frame 4; 1 earlier clip(s) kept)"
        ]
    elif policy == "split":
        names = [Path(c.origin).name for c in clips]
        assert names == ["v.mp4#seg000", "v.mp4#seg001", "v.mp4#part001#seg000", "v.mp4#part001#seg001"]
    else:
        assert loader.report.num_skipped == 0 and len(loader.report.notes) == 1


# ----------------------------------------------------------------------------- 2. min_length / max_length
@pytest.mark.parametrize("kind", sorted(LOADERS))
def test_every_loader_takes_the_shared_options_and_hands_them_to_clip_options(kind):
    assert set(SHARED_OPTIONS) == set(inspect.signature(ClipLoader.__init__).parameters) - {"self", "root"}
    assert set(SHARED_OPTIONS) <= set(loader_options(kind))
    source = inspect.getsource(LOADERS[kind].__init__)
    assert all(f"{name}={name}" in source for name in SHARED_OPTIONS), f"{kind} drops one of {SHARED_OPTIONS}"


@pytest.mark.parametrize("kind", ["image_folders", "npz"])
def test_import_applies_min_length_and_max_length(tmp_path, kind):
    root = tmp_path / "in"
    for name, frames in (("long", 30), ("short", 5), ("mid", 12)):
        if kind == "npz":
            write_npz(root / f"{name}.npz", frames)
        else:
            write_frames(root / name, [(16, 16)] * frames)
    metadata, report = import_videos(
        kind, root, tmp_path / "out", image_size=16, min_length=10, max_length=12, progress=False
    )
    suffix = ".npz" if kind == "npz" else ""
    assert report.skipped["too short (<10 frames)"] == [f"short{suffix} (5 frames)"]
    assert report.skipped["chunk tail too short (<10 frames)"] == [f"long{suffix}#seg002 (6 frames)"]
    assert [c["frames"] for c in metadata["clips"]] == [12, 12, 12]  # long: 12 + 12 (+ 6 dropped), mid: 12
    assert metadata["config"]["min_length"] == 10 and metadata["config"]["max_length"] == 12


def test_make_source_hands_the_top_level_lengths_to_the_loader(tmp_path):
    root, out = tmp_path / "frames", tmp_path / "clips"
    for name, frames in (("a", 30), ("b", 12), ("c", 22)):
        write_frames(root / name, [(16, 16)] * frames)
    args = ["make-source", "import.kind=image_folders", f"import.root={root}", f"out_dir={out}", "image_size=16"]
    assert main([*args, "min_length=20", "max_length=25", "progress=false"]) == 0
    metadata = json.loads((out / "metadata.json").read_text())
    assert [c["frames"] for c in metadata["clips"]] == [25, 22]
    assert "too short (<20 frames): b (12 frames)" in metadata["report"]
    assert "chunk tail too short (<20 frames): a#seg001 (5 frames)" in metadata["report"]


def test_max_length_is_refused_for_simulated_source_sets(tmp_path):
    cfg = SourceSetConfig(
        benchmark="metaworld", clips=1, out_dir=str(tmp_path), clip_length=10, min_length=5, max_length=5
    )
    with pytest.raises(ValueError, match=r"max_length=5 applies to imported videos only.*clip_length \+ 1 = 11"):
        cfg.validate()


# ----------------------------------------------------------------------------- 3. config errors
@pytest.mark.parametrize(
    ("kind", "options", "match"),
    [
        ("youtube", {}, r"unknown import\.kind 'youtube'; choose one of bridge, image_folders, lerobot, npz, nuscenes"),
        ("npz", {"colour": "red"}, r"import\.options\.colour is not an option of the 'npz' loader .*its options are "
         r"fps, frame_stride, image_key, image_size, max_length, min_length, on_size_change"),
        ("npz", {"fps": "ten"}, r"import\.options\.fps='ten' \(str\) is not accepted .*expected float or null"),
        ("image_folders", {"extensions": "png"}, r"extensions='png' \(str\).*expected a list of str"),
        ("npz", {"on_size_change": "crop"}, r"on_size_change='crop'.*expected one of 'skip', 'resize', 'split'"),
        ("npz", {"min_length": 0}, r"import\.options\.min_length must be an int >= 1, got 0; fix"),
    ],
)  # fmt: skip
def test_unknown_kinds_and_bad_options_are_one_line_config_errors(tmp_path, kind, options, match):
    write_npz(tmp_path / "in" / "a.npz", 4)
    with pytest.raises(ConfigError, match=match) as info:
        import_videos(kind, tmp_path / "in", tmp_path / "out", progress=False, **options)
    assert "\n" not in str(info.value) and not (tmp_path / "out").exists()


def test_an_unset_import_root_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match=r"import\.root is not set \(import\.kind='npz'\); fix: pass import\.root="):
        import_videos("npz", None, tmp_path / "out", progress=False)


def test_open_video_source_raises_config_errors_too(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown kind 'youtube'; choose one of bridge"):
        open_video_source("youtube", tmp_path)
    with pytest.raises(ConfigError, match=r"camera is not an option of the 'npz' loader"):
        open_video_source("npz", tmp_path, camera="images1")


def test_the_command_line_prints_a_bad_option_as_one_line(tmp_path, capsys):
    write_npz(tmp_path / "in" / "a.npz", 4)
    code = main(["make-source", "import.kind=npz", f"import.root={tmp_path / 'in'}", f"out_dir={tmp_path / 'out'}",
                 "+import.options.colour=red", "progress=false"])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code == 1 and "\n" not in err
    assert err.startswith("veorl make-source: import.options.colour is not an option of the 'npz' loader")


# ----------------------------------------------------------------------------- 4. symlink loops
@pytest.mark.parametrize("kind", ["image_folders", "npz", "video_folder"])
def test_symlink_loops_neither_hang_nor_crash_and_are_listed(tmp_path, kind):
    root = tmp_path / "root"
    if kind == "image_folders":
        write_frames(root / "a", [(16, 16)] * 3)
    else:
        write_npz(root / "a" / "x.npz", 3)
    os.symlink(root / "a", root / "a" / "loop")  # root/a/loop -> root/a
    os.symlink("self", root / "self")  # resolves to itself
    if kind == "video_folder":  # nothing to read but the loops: the error names them
        with pytest.raises(ValueError, match=r"found no video files.*not read \(symlink loop\): a/loop"):
            VideoFolderLoader(root)
        return
    loader = open_video_source(kind, root, image_size=16)
    assert len(loader.load_all()) == 1
    report = loader.report
    assert report.ignored == {LOOP: [f"a/loop (-> {root / 'a'})", "self (-> self)"]}
    assert report.num_ignored == 2 and report.num_skipped == 0
    assert "ignored 2: symlink loop: a/loop" in report.summary() and LOOP in report.fixes


def test_symlinked_folders_are_followed_once(tmp_path):
    root, outside = tmp_path / "root", tmp_path / "elsewhere"
    write_frames(root / "a", [(16, 16)] * 3)
    write_frames(outside / "b", [(16, 16)] * 4)
    os.symlink(outside, root / "linked")  # a dataset linked in from another disk: read
    os.symlink(root / "a", root / "again")  # a second path to a folder read already: listed, not read twice
    loader = ImageFolderLoader(root, image_size=16)
    assert sorted(Path(c.origin).relative_to(root).as_posix() for c in loader.load_all()) == ["a", "linked/b"]
    assert loader.report.ignored == {"folder already listed under another path": [f"again (-> {root / 'a'})"]}


def test_load_report_json_round_trip_keeps_ignored_and_reads_old_reports():
    report = LoadReport()
    report.add_clip(5)
    report.ignore(LOOP, "a/loop (-> a)", fix="remove it")
    data = json.loads(json.dumps(dataclasses.asdict(report)))
    assert LoadReport(**data) == report
    old = {key: value for key, value in data.items() if key != "ignored"}  # written before the field existed
    assert LoadReport(**old).ignored == {} and LoadReport(**old).read == 1


# ----------------------------------------------------------------------------- 5. files that are not npz
def test_files_named_npz_that_are_not_archives_are_named_skips(tmp_path):
    write_npz(tmp_path / "ok.npz", 4)
    with open(tmp_path / "text.npz", "w") as handle:
        handle.write("hello")
    np.save(tmp_path / "array.npy", np.zeros((4, 16, 16, 3), np.uint8))
    (tmp_path / "array.npy").rename(tmp_path / "array.npz")
    (tmp_path / "empty.npz").write_bytes(b"")
    loader = NpzClipLoader(tmp_path, image_size=16)
    assert len(loader.load_all()) == 1
    assert loader.report.skipped == {
        "not an npz archive": [
            "array.npz (a single .npy array, not an npz archive of named arrays)",
            "empty.npz (empty file)",
            "text.npz (a text file starting with 'hello', not a zip archive)",
        ]
    }
    assert "allow_pickle" not in loader.report.summary() and "np.savez" in loader.report.fixes["not an npz archive"]


# ----------------------------------------------------------------------------- 6. float frames
@pytest.mark.parametrize(
    ("values", "wanted", "unwanted"),
    [
        ([0.0, 0.5, 1.0], r"values in \[0, 1\], i\.e\. floats in \[0, 1\]; fix: .*\(x \* 255\)", "without scaling"),
        ([0.0, 17.0, 255.0], r"values in \[0, 255\], already in 0\.\.255; fix: cast .*x\.round\(\)", "* 255"),
        ([-2.0, 0.0, 300.0], r"values in \[-2, 300\], outside both \[0, 1\] and \[0, 255\]", "* 255"),
        ([np.nan, 0.0, 1.0], r"32 NaN and 0 infinite values \(finite values in \[0, 1\]\)", "* 255"),
    ],
)
def test_float_frames_get_the_hint_their_value_range_calls_for(values, wanted, unwanted):
    frames = np.resize(np.asarray(values, dtype=np.float32), (2, 4, 4, 3))
    with pytest.raises(ValueError, match=r"ep\.npz: frames must be uint8 \(0\.\.255\), got dtype float32: ") as info:
        validate_frames(frames, "ep.npz")
    assert info.match(wanted) and unwanted not in str(info.value)


def test_npz_float_frames_in_zero_one_get_the_scaling_hint(tmp_path):
    np.savez(tmp_path / "unit.npz", image=np.full((3, 8, 8, 3), 0.25, dtype=np.float32))
    hint = r"unit\.npz \(key 'image' float32 \(3, 8, 8, 3\): values in \[0\.25, 0\.25\], i\.e\. floats in \[0, 1\]"
    with pytest.raises(ValueError, match=rf"no usable clips.*frames not uint8: {hint}; fix: scale them to 0\.\.255"):
        NpzClipLoader(tmp_path).load_all()


def test_a_float_image_key_does_not_hide_uint8_frames_under_the_next_key(tmp_path):
    frames = np.full((3, 8, 8, 3), 7, dtype=np.uint8)
    np.savez(tmp_path / "both.npz", image=frames.astype(np.float32) / 255, pixels=frames)
    loader = NpzClipLoader(tmp_path, image_size=8)
    (clip,) = loader.load_all()
    assert (clip.frames == 7).all() and loader.report.num_skipped == 0
