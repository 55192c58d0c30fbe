"""Multi-seed benchmarks: a protocol (algorithms x tasks x seeds), a resumable harness, aggregated results.

* :mod:`~veorl_torchrl.benchmarking.protocol`: :class:`Protocol` (``configs/protocol/<name>.yaml``),
  :func:`load_protocol`, :func:`expand` (one :class:`RunSpec` per run);
* :mod:`~veorl_torchrl.benchmarking.harness`: :func:`run_protocol` (datasets, then one ``veorl train`` process
  per run, skipping finished runs) and ``main``, the ``veorl benchmark`` command;
* :mod:`~veorl_torchrl.benchmarking.aggregate`: :func:`collect_results`, :func:`aggregate` (mean, std and
  bootstrap interval over seeds), :func:`write_results` (CSV, JSON, markdown and plots).
"""

from veorl_torchrl.benchmarking.aggregate import aggregate, bootstrap_ci, collect_results, write_results
from veorl_torchrl.benchmarking.harness import ProtocolMismatch, run_protocol
from veorl_torchrl.benchmarking.protocol import (
    DatasetSpec,
    Protocol,
    ProtocolError,
    RunSpec,
    Task,
    datasets,
    expand,
    load_protocol,
)

__all__ = [
    "DatasetSpec",
    "Protocol",
    "ProtocolError",
    "ProtocolMismatch",
    "RunSpec",
    "Task",
    "aggregate",
    "bootstrap_ci",
    "collect_results",
    "datasets",
    "expand",
    "load_protocol",
    "run_protocol",
    "write_results",
]
