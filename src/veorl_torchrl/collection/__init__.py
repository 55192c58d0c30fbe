"""Collection: target datasets from the simulators, source-clip sets, rollouts, the worker pool and previews.

This package sits above :mod:`veorl_torchrl.data` (formats, caches, replay buffers; no simulator) and
:mod:`veorl_torchrl.envs` (the simulators): it drives envs and writes what ``data`` reads. Its modules import the
simulators' registry, so they are imported from their modules: ``veorl_torchrl.collection.collect``
(``collect_dataset``), ``veorl_torchrl.collection.source_set`` (``build_source_set``, ``import_videos``).
"""
