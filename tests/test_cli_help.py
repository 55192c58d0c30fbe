"""``veorl <command> --help`` prints the command's help instead of handing ``--help`` to hydra as an override."""

import pytest

from veorl_torchrl.cli import main


@pytest.mark.parametrize("flag", ["--help", "-h"])
def test_train_help_lists_the_options_and_the_config_groups(flag, capsys):
    assert main(["train", "not-an-override", flag]) == 0  # help wins; nothing is composed or run
    out = capsys.readouterr()
    assert out.err == "" and out.out.startswith("usage: veorl train [--config-dir DIR] [--print-config]")
    listing = out.out.split("config groups (group=option):\n")[1].split("\n\n")[0]
    groups = dict(line.split(None, 1) for line in listing.splitlines())
    assert "veorl" in groups["algorithm"].split(", ") and "dreamerv2" in groups["algorithm"].split(", ")
    assert "mechanism_small" in groups["preset"].split(", ")
    assert "protocol" not in groups  # protocols belong to `veorl benchmark`, not to train's overrides


def test_help_of_the_data_and_evaluation_commands(capsys):
    assert main(["collect", "--help"]) == 0
    out = capsys.readouterr().out
    assert "commands/collect.yaml" in out and "config groups" not in out
    assert main(["evaluate", "-h"]) == 0
    assert "this command also takes: checkpoint=PATH out=PATH" in capsys.readouterr().out
