"""veorl_torchrl: Video-Enhanced Offline RL (VeoRL, ICML 2025) as TorchRL components."""

__version__ = "0.1.0"
