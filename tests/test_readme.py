"""The README's Quick start and Python examples are real: run them."""
import re

import pytest

from conftest import REPO

README = (REPO / "README.md").read_text()


def section(title):
    match = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", README, re.S | re.M)
    assert match, f"README has no section {title!r}"
    return match.group(1)


def test_readme_starts_with_two_command_quick_start():
    assert README.startswith("## Quick start\n")
    blocks = re.findall(r"```bash\n(.*?)```", section("Quick start"), re.S)
    assert len(blocks) == 1
    lines = [line for line in blocks[0].splitlines() if line.strip()]
    assert len(lines) == 2
    assert "arap-sphere run samples/" in lines[0] and "pytest" in lines[1]
    sample = re.search(r"run (samples/\S+)", lines[0]).group(1)
    assert (REPO / sample).exists()


@pytest.mark.parametrize("title", ["Python API"])
def test_python_blocks_run(title, monkeypatch):
    monkeypatch.chdir(REPO)
    blocks = re.findall(r"```python\n(.*?)```", section(title), re.S)
    assert blocks
    namespace = {}
    for code in blocks:                 # later blocks reuse names of earlier ones
        exec(compile(code, f"README:{title}", "exec"), namespace)
    assert namespace["sphere"].certificate["certified"]
