"""A benchmark's result table: printed, and with ``--write-docs`` rewritten in docs/performance.md.

docs/performance.md holds one current table per benchmark, each between the markers
``<!-- bench:NAME -->`` and ``<!-- /bench:NAME -->``. :func:`write_docs` replaces the text between a
benchmark's markers (or appends the section when it has none) with the table, the date, the machine and the
command that produced it: the page is rewritten, never appended to, and the history stays in version control.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import re
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1] / "docs" / "performance.md"


def add_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--write-docs`` to a benchmark's argument parser."""
    parser.add_argument(
        "--write-docs", action="store_true", help="Rewrite this benchmark's table in docs/performance.md."
    )


def table(header: list[str], rows: list[list]) -> str:
    """A Markdown table of ``rows`` (cells formatted with str)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def machine() -> str:
    """The CPU model and core count, as the docs state them beside every number."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}"


def section(name: str, title: str, body: str, command: str | None = None) -> str:
    """The Markdown section of benchmark ``name``: a heading, how it was made, then ``body`` (a table and notes)."""
    command = command or "python " + " ".join([Path(sys.argv[0]).as_posix().split("/work/")[-1], *sys.argv[1:]])
    command = command.replace(" --write-docs", "")
    when = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d")
    head = f"<!-- bench:{name} -->\n## {title}\n\n`{command}` ({when}; {machine()})"
    return f"{head}\n\n{body.rstrip()}\n<!-- /bench:{name} -->"


def write_docs(name: str, title: str, body: str, command: str | None = None, path: Path = DOCS) -> Path:
    """Replace benchmark ``name``'s section of docs/performance.md (append it when missing)."""
    new = section(name, title, body, command)
    text = path.read_text() if path.exists() else "# Performance\n\nOne current table per benchmark.\n"
    pattern = re.compile(rf"<!-- bench:{re.escape(name)} -->.*?<!-- /bench:{re.escape(name)} -->", re.S)
    text = pattern.sub(lambda _: new, text, count=1) if pattern.search(text) else text.rstrip() + "\n\n" + new + "\n"
    path.write_text(text)
    return path


def emit(args: argparse.Namespace, name: str, title: str, body: str) -> None:
    """Print ``body`` and, with ``--write-docs``, rewrite the benchmark's section of docs/performance.md."""
    print(body)
    if getattr(args, "write_docs", False):
        print(f"wrote {write_docs(name, title, body)}")
