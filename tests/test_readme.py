"""The README's shape: a title, one description, the two-command Quick start.

.ci/run takes its test command from the Quick start block, so that block stays
two lines: install and map the sample, install the test extra and run pytest.
Every example of the README (and of docs/) is run by tests/test_docs_examples.py.
"""
import re

import pytest

from conftest import REPO

README = (REPO / "README.md").read_text()


def section(title, level=2):
    marks = "#" * level
    match = re.search(rf"^{marks} {re.escape(title)}\n(.*?)(?=^#{{1,{level}}} |\Z)", README, re.S | re.M)
    assert match, f"README has no section {title!r}"
    return match.group(1)


def test_readme_starts_with_title_description_and_quick_start():
    title, rest = README.split("\n", 1)
    assert re.fullmatch(r"# \S.*", title)
    description, rest = rest.strip("\n").split("\n\n", 1)
    assert description and not description.startswith("#")
    assert rest.startswith("## Quick start\n")


def test_quick_start_is_two_commands():
    blocks = re.findall(r"```bash\n(.*?)```", section("Quick start"), re.S)
    assert len(blocks) == 1
    lines = [line for line in blocks[0].splitlines() if line.strip()]
    assert lines == [
        "pip install . && arap-sphere run samples/fish.obj -o fish.sphere.ply --report fish.report.json",
        "pip install '.[test]' && python -m pytest -q",
    ]
    sample = re.search(r"run (samples/\S+)", lines[0]).group(1)
    assert (REPO / sample).exists()


def test_readme_is_short():
    assert len(README.splitlines()) < 260


@pytest.mark.parametrize("title", ["Usage", "Requirements", "Documentation", "Licence", "Mesh credits"])
def test_sections(title):
    assert section(title).strip()


def test_requirements_state_python_and_dependencies():
    text = section("Requirements")
    assert "Python 3.11" in text
    for name in ("pymeshlab", "numpy", "scipy", "fast-simplification", "cholespy", "numba", "tqdm",
                 "[plots]", "[dask]", "[test]"):
        assert name in text, name


def test_usage_shows_every_command_and_the_python_ways():
    text = section("Usage")
    for command in ("run", "script", "batch", "remesh", "render"):
        assert re.search(rf"^arap-sphere {command} ", text, re.M), command
    python = "\n".join(re.findall(r"```python\n(.*?)```", text, re.S))
    assert "parametrize(" in python and "MeshSet()" in python
    for image in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text):
        assert (REPO / image).exists(), image


def test_documentation_links_exist():
    links = re.findall(r"\]\((docs/[^)#]+)", README)
    assert links
    for link in links:
        assert (REPO / link).exists(), link
