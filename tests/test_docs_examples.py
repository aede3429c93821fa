"""Every example in README.md and docs/*.md runs.

Each ```bash block line that starts with ``arap-sphere `` is run as
``python -m meshlab_arap_sphere ...`` and must exit 0; each ```python block is
executed (the blocks of one file share a namespace).  The examples of one file
run in file order, in a fresh folder holding a copy of ``samples/``, so later
examples may use what earlier ones wrote.  Lines starting with ``pip`` are
skipped (installing is not tested here); anything else in a bash block is
refused, so that every shell line a reader sees in a bash block is tested.
Synopses and sample output belong in ```text blocks, which are not run.

Also checked: every option of every command appears in docs/cli.md, and no
page points at files users do not have.
"""
import os
import re
import shlex
import shutil
import subprocess
import sys

import pytest

from conftest import REPO

PAGES = [REPO / "README.md"] + sorted((REPO / "docs").glob("*.md"))
FENCE = re.compile(r"^(\s*)```(\S*)\s*$")


def fenced_blocks(path):
    """(language, first line number, body lines) of each fenced block, in file order."""
    lines = path.read_text(encoding="utf-8").splitlines()
    i = 0
    while i < len(lines):
        match = FENCE.match(lines[i])        # an opening fence (closing ones are consumed below)
        if match:
            indent, language = match.groups()
            start, body = i + 2, []
            i += 1
            while i < len(lines) and lines[i].strip() != "```":
                line = lines[i]
                body.append(line[len(indent):] if line.startswith(indent) else line.lstrip())
                i += 1
            yield language, start, body
        i += 1


def examples(path):
    """('command', line number, argv) and ('python', line number, code) in file order."""
    for language, start, body in fenced_blocks(path):
        if language == "python":
            yield "python", start, "\n".join(body) + "\n"
        elif language == "bash":
            for offset, line in enumerate(body):
                text = line.strip()
                if text.startswith("arap-sphere "):
                    yield "command", start + offset, shlex.split(text, comments=True)


def unrunnable_bash_lines(path):
    """Lines of bash blocks that are neither run nor skipped on purpose."""
    bad = []
    for language, start, body in fenced_blocks(path):
        if language != "bash":
            continue
        for offset, line in enumerate(body):
            text = line.strip()
            if text and not text.startswith(("#", "arap-sphere ", "pip ")):
                bad.append(f"{path.name}:{start + offset}: {text}")
    return bad


def page_id(path):
    return str(path.relative_to(REPO))


def test_pages_have_examples():
    counts = {page_id(p): sum(1 for _ in examples(p)) for p in PAGES}
    assert counts["README.md"] >= 7, counts          # run, Python, pymeshlab, script, batch, remesh, render
    for name in ("docs/cli.md", "docs/batch.md", "docs/python.md"):
        assert counts[name] >= 2, counts


@pytest.mark.parametrize("page", PAGES, ids=page_id)
def test_bash_blocks_hold_only_runnable_lines(page):
    assert unrunnable_bash_lines(page) == [], \
        "put synopses and output in ```text blocks; bash blocks are run by this test"


@pytest.mark.parametrize("page", PAGES, ids=page_id)
def test_no_paths_users_do_not_have(page):
    text = page.read_text(encoding="utf-8")
    assert "../shared" not in text
    assert "/work/" not in text


def slug(heading):
    """GitHub's anchor of a heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(path):
    text = re.sub(r"^```.*?^```", "", path.read_text(encoding="utf-8"), flags=re.S | re.M)
    return {slug(h) for h in re.findall(r"^#+ (.*)$", text, re.M)}


@pytest.mark.parametrize("page", PAGES, ids=page_id)
def test_links_resolve(page):
    broken = []
    for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text(encoding="utf-8")):
        if re.match(r"[a-z]+:", target):
            continue                                   # https:, mailto:
        file, _, anchor = target.partition("#")
        linked = (page.parent / file).resolve() if file else page
        if not linked.exists():
            broken.append(target)
        elif anchor and linked.suffix == ".md" and anchor not in anchors(linked):
            broken.append(target)
    assert broken == []


def test_cli_page_names_every_option():
    from meshlab_arap_sphere.cli.main import build_parser

    page = (REPO / "docs" / "cli.md").read_text(encoding="utf-8")
    sections = dict(re.findall(r"^## (\w+)\n(.*?)(?=^## |\Z)", page, re.S | re.M))
    parser = build_parser()
    commands = next(a for a in parser._actions if a.dest == "command").choices
    missing = []
    for name, sub in commands.items():
        section = sections.get(name)
        assert section is not None, f"docs/cli.md has no '## {name}' section"
        for action in sub._actions:
            for flag in action.option_strings:
                if flag != "-h" and flag != "--help" and f"`{flag}" not in section \
                        and f"{flag}`" not in section and f" {flag} " not in section:
                    missing.append(f"{name} {flag}")
    assert missing == []


@pytest.mark.parametrize("page", [p for p in PAGES if any(True for _ in examples(p))], ids=page_id)
def test_examples_run(page, tmp_path, monkeypatch):
    shutil.copytree(REPO / "samples", tmp_path / "samples")
    monkeypatch.chdir(tmp_path)
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    namespace = {"__name__": "__docs_example__"}
    for kind, line, payload in examples(page):
        where = f"{page_id(page)}:{line}"
        if kind == "python":
            exec(compile(payload, where, "exec"), namespace)
            continue
        proc = subprocess.run([sys.executable, "-m", "meshlab_arap_sphere", *payload[1:]],
                              cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, (f"{where}: {shlex.join(payload)} exited {proc.returncode}\n"
                                      f"stdout: {proc.stdout}\nstderr: {proc.stderr}")
