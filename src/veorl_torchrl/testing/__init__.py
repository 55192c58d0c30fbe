"""Small, real data sources and tiny model sizes for tests, examples and benchmarks (no simulator needed)."""

from veorl_torchrl.testing.synthetic import (
    SOURCE_STYLE,
    TARGET_STYLE,
    WorldStyle,
    random_actions,
    render_frames,
    rollout,
    smooth_actions,
    source_batch,
    target_batch,
    veorl_batch,
)
from veorl_torchrl.testing.tiny_models import TINY_WORLD_MODEL, tiny_world_model

__all__ = [
    "TINY_WORLD_MODEL",
    "SOURCE_STYLE",
    "TARGET_STYLE",
    "WorldStyle",
    "random_actions",
    "render_frames",
    "rollout",
    "smooth_actions",
    "source_batch",
    "target_batch",
    "tiny_world_model",
    "veorl_batch",
]
