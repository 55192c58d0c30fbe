"""The layering: ``data`` (formats, caches, buffers, loaders) imports no simulator (beyond what TorchRL imports
itself) and nothing of ``envs`` or ``collection``; ``collection`` is the layer that drives the envs."""

import pkgutil
import subprocess
import sys

import veorl_torchrl.data

_FORBIDDEN = (
    "veorl_torchrl.envs",
    "veorl_torchrl.collection",
    "metaworld",
    "mujoco",
    "highway_env",
    "crafter",
    "pygame",
)


def _imported_after(statement: str) -> set[str]:
    code = f"import sys\n{statement}\nprint('\\n'.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    return set(out.split())


def test_every_data_module_imports_no_simulator_and_no_upper_layer():
    names = [m.name for m in pkgutil.walk_packages(veorl_torchrl.data.__path__, "veorl_torchrl.data.")]
    assert "veorl_torchrl.data.replay" in names and "veorl_torchrl.data.video.loader" in names
    imported = _imported_after("\n".join(f"import {name}" for name in names))
    # what TorchRL brings by itself does not count (torchrl.envs imports mujoco when it is installed)
    imported -= _imported_after("import torchrl.envs, torchrl.data, torchrl.collectors")
    bad = sorted(m for m in imported if m.split(".")[0] in _FORBIDDEN or m.startswith(_FORBIDDEN[:2]))
    assert not bad, f"data modules import {bad}"


def test_collection_is_where_the_envs_come_in():
    imported = _imported_after("import veorl_torchrl.collection.collect")
    assert "veorl_torchrl.envs.registry" in imported
