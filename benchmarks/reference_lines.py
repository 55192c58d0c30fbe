"""Reference lines for a finished benchmark folder: run the scripted reference policies on its tasks and seeds, then
aggregate it again (reference rows and per-episode permutation tests in results.md / results.json).

For a folder with a ``protocol.yaml`` (e.g. ``benchmarks/results/cpu_small``), each policy (``zero``, ``random``)
runs as ``veorl reference policy=<p>`` with the protocol's ``common`` overrides, ``env``, ``seed`` and ``run_dir`` =
``<folder>/runs/<zero_action|random_action>/<task>/seed<k>/`` (the runs a protocol with ``references: [...]``
would have), so it sees the evaluation episodes of the folder's training runs of the same seed. Finished
reference runs are skipped. The protocol.yaml is left as it is (a protocol without references); the aggregate
keeps the rows of training runs whose folders are gone (``runs/`` is not in git) from the folder's previous
results.json and episodes.csv.

    MUJOCO_GL=egl .venv/bin/python benchmarks/reference_lines.py benchmarks/results/cpu_small
    .venv/bin/python benchmarks/reference_lines.py benchmarks/results/mechanism_small --policies zero random
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
import time
from pathlib import Path

from veorl_torchrl.benchmarking.aggregate import write_results
from veorl_torchrl.benchmarking.harness import DONE_STATUSES, LOG_FILE, PROTOCOL_FILE, run_status, train_command
from veorl_torchrl.benchmarking.protocol import REFERENCES, load_protocol, reference_runs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", type=Path, help="a benchmark results folder with a protocol.yaml")
    parser.add_argument("--policies", nargs="+", default=list(REFERENCES), choices=list(REFERENCES))
    parser.add_argument("--threads", type=int, default=1, help="threads of each reference run (default 1)")
    args = parser.parse_args(argv)
    protocol = load_protocol(args.folder / PROTOCOL_FILE)
    failed = 0
    for spec in reference_runs(protocol, args.folder, args.policies):
        name = f"{spec.algorithm}/{spec.task}/seed{spec.seed}"
        if run_status(spec.run_dir) in DONE_STATUSES:
            print(f"[reference] {name}: finished before, skipped", flush=True)
            continue
        command = train_command(spec, args.threads)
        spec.run_dir.mkdir(parents=True, exist_ok=True)
        started = time.perf_counter()
        with open(spec.run_dir / LOG_FILE, "a") as log:
            log.write(f"\n=== {time.strftime('%Y-%m-%d %H:%M:%S')} {shlex.join(command)}\n")
            log.flush()
            code = subprocess.run(command, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL).returncode
        wall = time.perf_counter() - started
        if code != 0 or run_status(spec.run_dir) not in DONE_STATUSES:
            failed += 1
            print(f"[reference] {name}: failed (exit code {code}); see {spec.run_dir / LOG_FILE}", file=sys.stderr)
        else:
            print(f"[reference] {name}: done in {wall:.0f} s", flush=True)
    paths = write_results(args.folder, args.folder, keep_saved=True)
    print("results: " + ", ".join(str(p) for p in paths.values()))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
