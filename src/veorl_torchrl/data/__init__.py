"""Data: key names, the episode format, dataset caches, replay buffers, the TorchRL layout adapter, video loaders.

``data`` imports no simulator: collection and source-set building, which drive the envs, live one layer up in
:mod:`veorl_torchrl.collection`. The video loaders are imported from :mod:`veorl_torchrl.data.video`.
"""

from veorl_torchrl.data import keys
from veorl_torchrl.data.cache import ActionBounds, CacheDirError, DatasetCache, load_cache
from veorl_torchrl.data.dataset_dir import episode_path, list_episode_files, read_metadata, write_metadata
from veorl_torchrl.data.episodes import EpisodeFileError, read_episode, validate_episode, write_episode
from veorl_torchrl.data.fingerprint import data_fingerprint, fingerprint_changes
from veorl_torchrl.data.load_report import LoadReport
from veorl_torchrl.data.replay import VeoRLBatchSampler, make_sequence_buffer, make_source_buffer, make_target_buffer
from veorl_torchrl.data.torchrl_dataset import register as _register_torchrl_dataset
from veorl_torchrl.data.torchrl_layout import FromTorchRLLayout, from_torchrl_layout, to_torchrl_layout

_register_torchrl_dataset()

__all__ = [
    "ActionBounds",
    "CacheDirError",
    "DatasetCache",
    "EpisodeFileError",
    "FromTorchRLLayout",
    "LoadReport",
    "VeoRLBatchSampler",
    "data_fingerprint",
    "episode_path",
    "fingerprint_changes",
    "from_torchrl_layout",
    "keys",
    "list_episode_files",
    "load_cache",
    "make_sequence_buffer",
    "make_source_buffer",
    "make_target_buffer",
    "read_episode",
    "read_metadata",
    "to_torchrl_layout",
    "validate_episode",
    "write_episode",
    "write_metadata",
]
