"""Calibrate (and check) the offset std of the Meta-World "medium" behaviour recipe.

For each task, :func:`~veorl_torchrl.envs.metaworld_policies.calibrate_obs_offset_std` bisects the per-episode
perception-offset std ``sigma`` (with 0.3 action noise) on state-only rollouts until the episode success
rate (success at any of the 500 steps) is about ``--target``. Then the chosen ``sigma`` is checked on
``--verify-episodes`` fresh episodes from another seed. The printed table is what
``MEDIUM_OBS_OFFSET_STD`` in ``veorl_torchrl/envs/metaworld_policies.py`` holds. Returns are Meta-World v3's
shaped rewards summed over 500 steps.

Run from the repository root (one process; 1 to 3 minutes per task on one core):

    python benchmarks/calibrate_metaworld_medium.py                      # the six paper tasks
    python benchmarks/calibrate_metaworld_medium.py --tasks reach push   # other tasks
    python benchmarks/calibrate_metaworld_medium.py --verify-only        # check the stored table only
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from veorl_torchrl.envs.metaworld import PAPER_TASKS  # noqa: E402
from veorl_torchrl.envs.metaworld_policies import (  # noqa: E402
    MEDIUM_ACTION_NOISE_STD,
    MEDIUM_OBS_OFFSET_STD,
    MetaWorldScriptedPolicy,
    calibrate_obs_offset_std,
    evaluate_state_only,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=list(PAPER_TASKS), help="tasks (default: the six paper tasks)")
    parser.add_argument("--target", type=float, default=0.4, help="wanted episode success rate (0.4)")
    parser.add_argument("--episodes", type=int, default=30, help="episodes per bisection candidate (30)")
    parser.add_argument("--seed", type=int, default=0, help="env / policy seed of the calibration episodes (0)")
    parser.add_argument("--verify-episodes", type=int, default=40, help="fresh episodes to check sigma on (40)")
    parser.add_argument("--verify-seed", type=int, default=1000, help="seed of the check episodes (1000)")
    parser.add_argument("--verify-only", action="store_true", help="skip calibration, check MEDIUM_OBS_OFFSET_STD")
    parser.add_argument("--no-progress", action="store_true", help="hide the tqdm bars")
    args = parser.parse_args()

    rows = []
    for task in args.tasks:
        start = time.perf_counter()
        short = task.removesuffix("-v3")
        if args.verify_only:
            if short not in MEDIUM_OBS_OFFSET_STD:
                parser.error(f"--verify-only: no stored sigma for task {short!r}; drop --verify-only to calibrate it")
            sigma, calib = MEDIUM_OBS_OFFSET_STD[short], None
        else:
            calib = calibrate_obs_offset_std(
                task, target=args.target, episodes=args.episodes, seed=args.seed, show_progress=not args.no_progress
            )
            sigma = calib.obs_offset_std
            print(f"{short}: history {[(round(s, 4), round(r, 3)) for s, r in calib.history]}", flush=True)
        policy = MetaWorldScriptedPolicy(task, obs_offset_std=sigma, action_noise_std=MEDIUM_ACTION_NOISE_STD)
        success, returns = evaluate_state_only(task, policy, episodes=args.verify_episodes, seed=args.verify_seed)
        rows.append((short, sigma, calib, success.mean(), returns.mean(), returns.std(), time.perf_counter() - start))

    print()
    print(
        f"medium recipe: action noise {MEDIUM_ACTION_NOISE_STD}, target success {args.target}; calibration "
        f"{args.episodes} episodes (seed {args.seed}), check {args.verify_episodes} episodes (seed {args.verify_seed})"
    )
    print(f"{'task':14s} {'sigma':>7s} {'calib succ':>10s} {'check succ':>10s} {'check return':>16s} {'time s':>7s}")
    for short, sigma, calib, rate, mean, std, seconds in rows:
        calib_rate = f"{calib.success_rate:.3f}" if calib is not None else "-"
        print(f"{short:14s} {sigma:7.4f} {calib_rate:>10s} {rate:10.3f} {mean:9.1f} ± {std:5.1f} {seconds:7.1f}")
    print()
    print("MEDIUM_OBS_OFFSET_STD = {")
    for short, sigma, *_ in rows:
        print(f'    "{short}": {sigma:.4f},')
    print("}")


if __name__ == "__main__":
    main()
