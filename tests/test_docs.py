"""Every code block of README.md and docs/**/*.md that is meant to run is run here, against a real store.

A fenced block is classified by its language and by the line right before its opening fence:

* ``<!-- not run: REASON -->`` right before a block: not run, and REASON says why (a dataset that is not in
  this repository, hours of training, credentials, a ``make`` target). Every other ``python`` or ``bash``
  block runs, so a new example must either work here or say why it cannot.
* ``python``: executed in a new namespace, in a folder holding ``store.zarr`` and ``s.zarr`` (copies of one
  small real Meta-world store: pick-place-v3 and drawer-open-v3, one episode each, 30 steps, cameras corner,
  corner2 and gripperPOV at 64 px, the demo store of ``make demo`` in miniature) and ``tests`` (this
  repository's test data, e.g. ``tests/data/bridge_dataset``).
* ``bash``: every command is an ``e2data`` command (``&&`` chains, ``VAR=value`` prefixes, ``\\``
  continuations, ``# comments`` and ``> file`` are understood); each runs in-process through the CLI, in
  order, in a fresh copy of that folder, and must exit 0.
* ``yaml``: parsed with ``yaml.safe_load``. ``text`` (layouts, outputs) and ``json`` are not code. A fence
  without a language is an error: say ``text``.

The store is made once per test session (~15 s of MuJoCo rendering); each block then costs what its
commands cost.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
RUN = {"python", "bash"}  # languages of code that runs
DATA = {"yaml", "text", "json"}  # languages of blocks that are not code
FENCE = re.compile(r"^\s*```(\S*)\s*$")
SKIP = re.compile(r"^<!-- not run: (\S.*?) -->$")


@dataclass
class Block:
    page: str  # path relative to the repository
    line: int  # line of the opening fence (1-based)
    lang: str
    code: str
    skip: str | None  # the reason of a `not run` marker

    def __str__(self) -> str:
        return f"{self.page}:{self.line}"


def blocks(text: str, page: str = "<text>") -> list[Block]:
    """The fenced code blocks of a Markdown text, each with its language and its `not run` reason."""
    out, lines, i = [], text.splitlines(), 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        start, body = i, []
        i += 1
        while i < len(lines) and not FENCE.match(lines[i]):
            body.append(lines[i])
            i += 1
        if i == len(lines):
            raise AssertionError(f"{page}:{start + 1}: a code block is never closed")
        before = next((lines[j].strip() for j in range(start - 1, -1, -1) if lines[j].strip()), "")
        skip = SKIP.match(before)
        out.append(Block(page, start + 1, m.group(1), textwrap.dedent("\n".join(body)), skip and skip.group(1)))
        i += 1
    return out


def classify(block: Block) -> str | None:
    """Why ``block`` is not classified (None when it is): a fence needs a known language."""
    if not block.lang:
        return "a fence without a language (use `text` for layouts and outputs)"
    if block.lang not in RUN | DATA:
        return f"language {block.lang!r}: expected one of {sorted(RUN | DATA)}"
    if block.skip and block.lang not in RUN:
        return "a `not run` marker on a block that is not code"
    return None


ALL = [b for page in PAGES for b in blocks(page.read_text(), str(page.relative_to(ROOT)))]


def commands(code: str) -> list[tuple[dict, list[str], str | None]]:
    """The commands of a bash block: (environment, argv, file its stdout goes to)."""
    out = []
    for line in code.replace("\\\n", " ").splitlines():
        words = shlex.split(line, comments=True)
        while words:
            cut = words.index("&&") if "&&" in words else len(words)
            part, words = words[:cut], words[cut + 1 :]
            env = {}
            while part and re.fullmatch(r"[A-Z_][A-Z0-9_]*=.*", part[0]):
                key, value = part.pop(0).split("=", 1)
                env[key] = value
            stdout = None
            if ">" in part:
                k = part.index(">")
                part, stdout = part[:k], part[k + 1]
            if part:
                out.append((env, part, stdout))
    return out


@pytest.fixture
def workdir(docs_store, tmp_path, monkeypatch) -> Path:
    """A fresh copy of the folder every block runs in (``docs_store``, in conftest.py; see the module docstring)."""
    shutil.copytree(docs_store / "store.zarr", tmp_path / "store.zarr")
    shutil.copytree(docs_store / "store.zarr", tmp_path / "s.zarr")
    (tmp_path / "tests").symlink_to(ROOT / "tests")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("E2DATA_STORE", raising=False)
    return tmp_path


def run_bash(block: Block, folder: Path) -> None:
    from e2data.cli import app

    runner = CliRunner()
    for env, argv, stdout in commands(block.code):
        where = f"{block}: `{shlex.join(argv)}`"
        assert argv[0] == "e2data", f"{where}: only e2data commands run here; mark the block `not run` and say why"
        res = runner.invoke(app, argv[1:], env=env or None)
        assert res.exit_code == 0, f"{where} exited {res.exit_code}:\n{res.output}\n{res.exception!r}"
        if stdout:
            (folder / stdout).write_text(res.stdout)


def run_python(block: Block) -> None:
    exec(compile(block.code, str(block), "exec"), {"__name__": "__doc_example__"})


def test_every_block_is_classified():
    problems = [f"{b}: {why}" for b in ALL if (why := classify(b))]
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("block", [b for b in ALL if b.lang in RUN and not b.skip], ids=str)
def test_block_runs(block, workdir):
    if block.lang == "python":
        run_python(block)
    else:
        run_bash(block, workdir)


@pytest.mark.parametrize("block", [b for b in ALL if b.lang == "yaml"], ids=str)
def test_yaml_block_parses(block):
    assert yaml.safe_load(block.code) is not None, f"{block}: empty YAML"


# --- the rules themselves: a test that could not fail would prove nothing


def test_unmarked_and_unlabelled_blocks_are_not_classified():
    page = "intro\n\n```\ntree/\n```\n\n<!-- not run: needs the DROID release -->\n```bash\ne2data x\n```\n"
    page += "\n```bash\ne2data info\n```\n\n<!-- not run: no reason -->\n```text\nout\n```\n```rust\nfn\n```\n"
    found = blocks(page)
    assert [b.skip for b in found] == [None, "needs the DROID release", None, "no reason", None]
    assert [classify(b) is None for b in found] == [False, True, True, False, False]
    with pytest.raises(AssertionError, match="never closed"):
        blocks("```bash\ne2data info\n")


def test_commands_are_parsed_like_a_shell():
    code = "e2data info --store s.zarr   # a comment\nE2DATA_STORE=s.zarr e2data validate && e2data a \\\n  --b 'c d'\n"
    code += "e2data convert rlds --inspect > spec.yaml\n"
    assert commands(code) == [
        ({}, ["e2data", "info", "--store", "s.zarr"], None),
        ({"E2DATA_STORE": "s.zarr"}, ["e2data", "validate"], None),
        ({}, ["e2data", "a", "--b", "c d"], None),
        ({}, ["e2data", "convert", "rlds", "--inspect"], "spec.yaml"),
    ]


def test_a_failing_command_or_another_program_fails_the_block(workdir):
    with pytest.raises(AssertionError, match="exited 1"):
        run_bash(Block("x.md", 1, "bash", "e2data info --store missing.zarr", None), workdir)
    with pytest.raises(AssertionError, match="only e2data commands"):
        run_bash(Block("x.md", 1, "bash", "pip install e2data", None), workdir)
    assert os.path.isdir("store.zarr")
