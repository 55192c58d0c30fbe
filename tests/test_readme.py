"""Every Python block of README.md runs as written: the blocks are executed in order, in one namespace (as a
reader pasting them into one session would), in a temporary working directory."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
_BLOCK = re.compile(r"^```python\n(.*?)^```", re.MULTILINE | re.DOTALL)


def python_blocks(text: str) -> list[str]:
    """The bodies of the ```python fenced blocks of a markdown text, in order."""
    return _BLOCK.findall(text)


def test_the_block_extractor_finds_python_blocks_only():
    text = "a\n```python\nx = 1\n```\n```bash\nls\n```\n```python\ny = 2\n```\n"
    assert python_blocks(text) == ["x = 1\n", "y = 2\n"]


def test_readme_python_blocks_run_as_written(tmp_path, monkeypatch):
    pytest.importorskip("metaworld")  # one block opens a Meta-World env
    blocks = python_blocks(README.read_text())
    assert len(blocks) >= 6
    for block in blocks:
        code = re.sub(r"#.*", "", block)  # comments may show what fails; the code may not hold placeholders
        assert "..." not in code, f"a README block holds a placeholder:\n{block}"
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__readme__"}
    for index, block in enumerate(blocks):
        try:
            exec(compile(block, f"README.md python block {index}", "exec"), namespace)
        except Exception as err:  # name the block that failed
            raise AssertionError(f"README python block {index} failed: {type(err).__name__}: {err}\n{block}") from err
