"""Data: key names, the episode format, dataset caches, replay buffers, collection and source-clip sets.

Heavier pieces (collection, which imports the simulators' registry; the video loaders) are imported from
their modules: ``veorl_torchrl.data.collect``, ``veorl_torchrl.data.source_set``, ``veorl_torchrl.data.video``.
"""

from veorl_torchrl.data import keys
from veorl_torchrl.data.cache import ActionBounds, DatasetCache, load_cache
from veorl_torchrl.data.dataset_dir import episode_path, list_episode_files, read_metadata, write_metadata
from veorl_torchrl.data.episodes import EpisodeFileError, read_episode, validate_episode, write_episode
from veorl_torchrl.data.load_report import LoadReport
from veorl_torchrl.data.replay import VeoRLBatchSampler, make_sequence_buffer, make_source_buffer, make_target_buffer
from veorl_torchrl.data.torchrl_dataset import register as _register_torchrl_dataset

_register_torchrl_dataset()

__all__ = [
    "ActionBounds",
    "DatasetCache",
    "EpisodeFileError",
    "LoadReport",
    "VeoRLBatchSampler",
    "episode_path",
    "keys",
    "list_episode_files",
    "load_cache",
    "make_sequence_buffer",
    "make_source_buffer",
    "make_target_buffer",
    "read_episode",
    "read_metadata",
    "validate_episode",
    "write_episode",
    "write_metadata",
]
