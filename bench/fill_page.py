"""Replace a generated block of a markdown page with a command's output (the page's data stay in files).

    python bench/fill_page.py docs/bf16.md bf16-tables -- make -s bf16-tables

rewrites what lies between ``<!-- begin bf16-tables -->`` and ``<!-- end bf16-tables -->`` in the page with
the command's standard output; the rest of the page is left as it is. The command must succeed.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def fill(page: Path, name: str, text: str) -> None:
    """Put ``text`` between the page's begin/end markers called ``name``."""
    begin, end = f"<!-- begin {name} -->", f"<!-- end {name} -->"
    content = page.read_text()
    if content.count(begin) != 1 or content.count(end) != 1 or content.index(begin) > content.index(end):
        raise SystemExit(f"{page}: needs exactly one {begin!r} followed by one {end!r}")
    head, rest = content.split(begin)
    _, tail = rest.split(end)
    page.write_text(f"{head}{begin}\n{text.strip()}\n{end}{tail}")


def main() -> None:
    if len(sys.argv) < 5 or sys.argv[3] != "--":
        raise SystemExit("usage: fill_page.py PAGE NAME -- COMMAND ...")
    page, name, command = Path(sys.argv[1]), sys.argv[2], sys.argv[4:]
    out = subprocess.run(command, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"{' '.join(command)} exited with {out.returncode}:\n{out.stderr}")
    fill(page, name, out.stdout)


if __name__ == "__main__":
    main()
