"""The README and docs/ say only what the code does: every embedded figure table equals the record file it names,
every record's command is quoted and still writes a record of the same table (run small), and every command in a
code block runs.

Commands are shell lines in the indented or ```bash blocks of README.md and docs/*.md. Each is run from the
repository root with its bounds made small where it is a benchmark (fewer seeds, vehicles, runs; its --out in a
temporary directory); a command that needs ArduCopter SITL is skipped where the binary is absent; a line with
placeholders (`...`) is not a command. The one command run elsewhere is named in COVERED_ELSEWHERE.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from gcs_planner.records import embedded_records, table_of
from gcs_planner.service.arducopter_sitl import find_binary

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
COVERED_ELSEWHERE = {  # command -> the test that runs it
    "gcs-planner fly missions/paper-10.toml --sim arducopter":
        "tests/test_arducopter_sitl.py::test_paper10_fleet_flies_on_the_plans_clock_on_arducopter",
    "gcs-planner fly --sim px4 --profile px4":
        "tests/test_px4_sitl.py::test_fly_sim_px4_flies_paper5_and_keeps_its_separation",
}
# benchmark options -> the small values a check run uses (a record of the same table, in seconds)
SMALL = {"--seeds": "1", "--drones": "5", "--repeat": "1", "--paper-seeds": "1", "--vehicles": "2", "--items": "10",
         "--fault-runs": "1", "--loss": "0", "--fault-profiles": "px4", "--scenarios": "missions/paper-5.toml",
         "--cli-runs": "1"}
EXTRA_SMALL = {"--faults": ["--fault-vehicles", "2", "--fault-items", "10"],
               "--flight": ["--scenarios", "missions/paper-5.toml"]}
PAPER_TABLE_SMALL = ["--scenario", "missions/paper-5.toml", "--method", "paper-original"]


def _blocks(text: str) -> list[str]:
    """Shell lines of the indented (4 spaces, after a blank line) and ```bash blocks of a markdown text."""
    lines: list[str] = []
    fenced = False
    for k, line in enumerate(text.splitlines()):
        if line.startswith("```"):
            fenced = line.strip() == "```bash" if not fenced else False
            continue
        if fenced:
            lines.append(line.strip())
        elif line.startswith("    ") and not line.startswith("     "):
            prev = text.splitlines()[k - 1] if k else ""
            if prev.strip() == "" or prev.startswith("    "):
                lines.append(line.strip())
    return [re.sub(r"\s+#.*$", "", ln) for ln in lines if ln and not ln.startswith("#")]


def _commands() -> list[tuple[str, str]]:
    """(first page quoting it, command) of every distinct command in a code block."""
    out, seen = [], set()
    for doc in DOCS:
        for line in _blocks(doc.read_text(encoding="utf-8")):
            plain = " ".join(shlex.split(line.replace(".venv/bin/", "")))
            if line.split()[0].split("/")[-1] in ("gcs-planner", "sitl-stub", "python", "bash") and plain not in seen:
                seen.add(plain)
                out.append((doc.name, line))
    return out


def _quoted_bench_commands() -> set[str]:
    """Every `gcs-planner bench ... --out docs/bench/...` (or another benchmark module's) quoted in backticks (may
    be wrapped over lines)."""
    found = set()
    for doc in DOCS:
        text = doc.read_text(encoding="utf-8")
        for m in re.finditer(r"`((?:gcs-planner bench|python -m gcs_planner\.planning\.paper\.table"
                             r"|python -m gcs_planner\.server\.loadtest)[^`]*)`", text):
            command = " ".join(m.group(1).split())
            if "--out docs/bench/" in command:
                found.add(command)
    return found


def _argv(command: str) -> list[str]:
    """A documented command as argv (the project's own entry points, from the venv)."""
    words = shlex.split(command)
    name = words[0].split("/")[-1]
    bindir = Path(sys.executable).parent
    if name == "gcs-planner":
        return [str(bindir / "gcs-planner"), *words[1:]]
    if name == "sitl-stub":
        return [str(bindir / "sitl-stub"), *words[1:]]
    if name == "python":
        return [sys.executable, *words[1:]]
    return words


def _small(argv: list[str], out_dir: Path) -> list[str]:
    """The benchmark made small, writing its record to out_dir."""
    out, k = [], 0
    while k < len(argv):
        word = argv[k]
        if word in SMALL and k + 1 < len(argv):
            out += [word, SMALL[word]]
            k += 2
            continue
        if word == "--out" and k + 1 < len(argv):
            out += ["--out", str(out_dir)]
            k += 2
            continue
        out.append(word)
        out += EXTRA_SMALL.get(word, [])
        k += 1
    if "gcs_planner.planning.paper.table" in argv:
        out += PAPER_TABLE_SMALL
    return out


def _run(argv: list[str], timeout_s: float) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s, env=env, check=False)


def test_every_embedded_table_is_its_record() -> None:
    seen = 0
    for doc in DOCS:
        for path, body in embedded_records(doc.read_text(encoding="utf-8")):
            record = ROOT / path
            assert record.is_file(), f"{doc.name} embeds {path}, which does not exist"
            assert body == table_of(record.read_text(encoding="utf-8")), (
                f"{doc.name}: the table of {path} differs from the file (python -m gcs_planner.records "
                f"README.md docs/*.md refreshes it)")
            seen += 1
    assert seen >= 8


def test_every_record_names_a_quoted_command() -> None:
    quoted = _quoted_bench_commands()
    records = sorted((ROOT / "docs" / "bench").glob("*/bench.md"))
    assert records
    for record in records:
        m = re.search(r"- command: `([^`]+)`", record.read_text(encoding="utf-8"))
        assert m, record
        assert " ".join(m.group(1).split()) in quoted, f"{record}: its command is not quoted in README or docs/"


@pytest.mark.timeout(900)
@pytest.mark.parametrize("command", sorted(_quoted_bench_commands()))
def test_every_quoted_benchmark_still_writes_its_table(command: str, tmp_path: Path) -> None:
    if "--sim arducopter" in command and find_binary() is None:
        pytest.skip("ArduCopter SITL binary not found (../shared/ardupilot/arducopter or $GCS_ARDUCOPTER)")
    m = re.search(r"--out (\S+)", command)
    assert m, f"a quoted benchmark writes a record: {command}"
    recorded = table_of((ROOT / m.group(1) / "bench.md").read_text(encoding="utf-8"))
    res = _run(_small(_argv(command), tmp_path), 850.0)
    assert (tmp_path / "bench.md").is_file(), res.stderr[-2000:]
    fresh = table_of((tmp_path / "bench.md").read_text(encoding="utf-8"))
    header = [ln for ln in recorded.splitlines() if ln.startswith("| ")][0]
    assert header in fresh.splitlines(), f"{command}: the table's columns changed:\n{fresh}"


@pytest.mark.timeout(600)
@pytest.mark.parametrize(("doc", "command"), _commands())
def test_every_command_in_a_code_block_runs(doc: str, command: str, tmp_path: Path) -> None:
    if "..." in command or command in ("bash .ci/install && .venv/bin/gcs-planner fly",):
        pytest.skip("a template with placeholders / the installer itself (CI runs it)")
    if ".venv/bin/python -m pytest" in command:
        pytest.skip("the test command itself (CI runs it)")
    plain = " ".join(shlex.split(command.replace(".venv/bin/", "")))
    if plain in COVERED_ELSEWHERE:
        pytest.skip(f"run by {COVERED_ELSEWHERE[plain]}")
    if "--sim arducopter" in command and find_binary() is None:
        pytest.skip("ArduCopter SITL binary not found (../shared/ardupilot/arducopter or $GCS_ARDUCOPTER)")
    argv = _argv(command)
    if "gcs_planner.planning.paper.table" in command:
        argv += PAPER_TABLE_SMALL
    # outputs go to a temporary directory, not into the checkout
    argv = [str(tmp_path / Path(a).name) if a.startswith("out/") else a for a in argv]
    if "fly" in argv and "--out" not in argv:
        argv += ["--out", str(tmp_path / "fly")]
    if "verify" in argv or "check" in argv:
        plan = _run(_argv("gcs-planner plan missions/paper-5.toml --out x")[:-1] + [str(tmp_path / "paper-5")],
                    300.0)
        assert plan.returncode == 0, plan.stderr
    res = _run(argv, 550.0)
    assert res.returncode == 0, f"{doc}: {command}\n{res.stdout[-1500:]}\n{res.stderr[-1500:]}"


def test_sync_fills_empty_blocks_without_touching_the_text_between(tmp_path: Path) -> None:
    """An empty block must not swallow the prose after it (a lazy match once ran on to the next block's end)."""
    from gcs_planner.records import sync_records

    for name, table in (("a", "| a |\n|---|\n| 1 |"), ("b", "| b |\n|---|\n| 2 |")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "bench.md").write_text(f"# {name}\n\n<!-- table -->\n{table}\n<!-- /table -->\n")
    doc = tmp_path / "doc.md"
    doc.write_text("intro\n<!-- record: a/bench.md -->\n<!-- /record -->\nprose between\n"
                   "<!-- record: b/bench.md -->\nstale\n<!-- /record -->\nend\n")
    assert sync_records(doc, root=tmp_path)
    text = doc.read_text()
    assert "prose between" in text and "end" in text and "stale" not in text
    assert embedded_records(text) == [("a/bench.md", "| a |\n|---|\n| 1 |"), ("b/bench.md", "| b |\n|---|\n| 2 |")]
    assert not sync_records(doc, root=tmp_path)  # idempotent


def test_every_package_folder_has_its_docs_page_and_readme_row() -> None:
    """docs/ covers every package folder: each is named in README's layout, in docs/architecture.md and in the
    docs index (docs/README.md) beside the page that describes it."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    architecture = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    index = (ROOT / "docs" / "README.md").read_text(encoding="utf-8")
    folders = sorted(p.name for p in (ROOT / "gcs_planner").iterdir()
                     if p.is_dir() and (p / "__init__.py").is_file())
    assert len(folders) >= 8
    for name in folders:
        path = f"gcs_planner/{name}/"
        assert path in readme, f"README.md's layout does not name {path}"
        assert path in architecture, f"docs/architecture.md does not name {path}"
        assert path in index or f"`{name}/" in index, f"docs/README.md does not point at a page for {path}"
