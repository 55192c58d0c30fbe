"""Small, real data sources for tests, examples and benchmarks (no simulator needed)."""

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

__all__ = [
    "SOURCE_STYLE",
    "TARGET_STYLE",
    "WorldStyle",
    "random_actions",
    "render_frames",
    "rollout",
    "smooth_actions",
    "source_batch",
    "target_batch",
    "veorl_batch",
]
