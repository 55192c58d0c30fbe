"""``python -m veorl_torchrl <command> ...``: the ``veorl`` command line."""

from veorl_torchrl.cli import main

raise SystemExit(main())
