"""Benchmark records: a result table with where it came from, written so that docs quote files, not memory.

`gcs-planner bench ... --out DIR` writes DIR/bench.md (the table between `<!-- table -->` markers, then the command
that made it, the commit, the machine and the date) and DIR/bench.json (the data and the same provenance). The
README and docs/ embed a record's table between `<!-- record: PATH -->` and `<!-- /record -->`;
tests/test_docs.py checks every embedded table against its file and runs every quoted command.
"""

from __future__ import annotations

import os
import platform
import re
import subprocess
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from gcs_planner.files import write_json_atomic, write_text_atomic

TABLE_START, TABLE_END = "<!-- table -->", "<!-- /table -->"
_REPO = Path(__file__).resolve().parents[1]


def _commit() -> str:
    """The repository's short commit, '+dirty' when its tracked files have changes; 'unknown' outside git."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=_REPO, capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=_REPO,
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def machine() -> dict[str, Any]:
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    return {"python": platform.python_version(), "platform": platform.platform(), "cpu": cpu, "cores": cores,
            "load_average_1min_at_end": round(load, 2)}


def provenance(command: str) -> dict[str, Any]:
    return {"command": command, "commit": _commit(), "machine": machine(),
            "date_utc": datetime.now(UTC).strftime("%Y-%m-%d %H:%M")}


def write_record(out_dir: Path, title: str, table_md: str, data: dict[str, Any], command: str) -> dict[str, Any]:
    """DIR/bench.md and DIR/bench.json (atomic); returns the provenance written."""
    prov = provenance(command)
    m = prov["machine"]
    text = (f"# {title}\n\n{TABLE_START}\n{table_md.strip()}\n{TABLE_END}\n\n"
            f"- command: `{command}`\n- commit: {prov['commit']}\n- machine: {m['cpu']}, {m['cores']} cores, "
            f"Python {m['python']}, load average {m['load_average_1min_at_end']} at the end\n"
            f"- date: {prov['date_utc']} UTC\n")
    write_text_atomic(Path(out_dir) / "bench.md", text)
    write_json_atomic(Path(out_dir) / "bench.json", {**data, "provenance": prov})
    return prov


def table_of(record_md: str) -> str:
    """The table of a bench.md (between its markers)."""
    m = re.search(re.escape(TABLE_START) + r"\n(.*?)\n" + re.escape(TABLE_END), record_md, re.S)
    if m is None:
        raise ValueError("no table markers in the record")
    return m.group(1).strip()


# a block's body never spans another block's opening (an empty block must not swallow the text after it)
RECORD_BLOCK = re.compile(r"(<!-- record: (?P<path>[^ ]+) -->\n)(?P<body>(?:(?!<!-- record: ).)*?)(<!-- /record -->)",
                          re.S)


def embedded_records(text: str) -> list[tuple[str, str]]:
    """(record path, embedded table) of every `<!-- record: PATH -->` block of a markdown text."""
    return [(m.group("path"), m.group("body").strip()) for m in RECORD_BLOCK.finditer(text)]


def sync_records(doc: Path, root: Path = _REPO) -> bool:
    """Replace every embedded record table of doc with its record file's table; True if the file changed."""
    text = doc.read_text(encoding="utf-8")

    def table(m: re.Match[str]) -> str:
        return m.group(1) + table_of((root / m.group("path")).read_text(encoding="utf-8")) + "\n" + m.group(4)

    new = RECORD_BLOCK.sub(table, text)
    if new != text:
        write_text_atomic(doc, new)
    return new != text


def main(argv: list[str] | None = None) -> int:
    """`python -m gcs_planner.records README.md docs/*.md`: refresh the embedded record tables."""
    import sys

    paths = [Path(p) for p in (argv if argv is not None else sys.argv[1:])]
    for p in paths:
        if sync_records(p):
            print(f"updated {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
