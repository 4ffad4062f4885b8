"""tools/check_words.py: the words about how the project was made are found, and only those."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tools.check_words import scan, scan_text

ROOT = Path(__file__).resolve().parents[1]

#: Each line must give exactly the words after it.
POSITIVES = [
    ("As promised in issue 14, the tuned parameters.", "issue 14"),
    ("see issue #9 for the reason", "issue #9"),
    ("Fixed (issues 9 and 10).", "issues 9"),
    ("measured in the fifteenth session on the VM", "fifteenth session"),
    ("Earlier sessions' misses were the sampler.", "Earlier sessions"),
    ("What this session changed on the hot path", "this session"),
    ("the previous session's code", "previous session"),
    ("left for the next session", "next session"),
    ("as in session 12", "session 12"),
    ("re-measured at the end of the session", "end of the session"),
    ("223.5 s a session earlier", "a session earlier"),
    ("on branch speed9 it ran faster", "branch speed9"),
    ("merged from branch wt-docs", "branch wt-docs"),
    ("the pre-refactor tree", "pre-refactor"),
    ("as the closing note says", "closing note"),
    ("10.1 s at 30f6af8", "at 30f6af8"),
    ("the code before it (fc883bf, before joint planning)", "fc883bf"),
    ("since commit 5d23158 the engine", "commit 5d23158"),
]

#: Zenoh sessions, and words that only look alike.
NEGATIVES = [
    "Each node opens a Zenoh session and closes it on exit.",
    "    session.close()",
    "with transport.open(cfg) as session:",
    "Zenoh sessions as context managers: closed on every path.",
    "Through a router: whether this session has it now, and when it lost it",
    "a token gone while this session still has the router",
    "everything it published, plus one session's overhead",
    "For each endpoint, one session with no certificate",
    "the launcher's own session, opened last",
    "the else branch of the conditional",
    "each branch of the delivery tree carries the union of the rows",
    "see docs/network.md, section 4, for the issue of late messages",
    "a sha256 digest of the sources: 3f2a9c1d0e8b7a6f",
    "the first sample; the second send; the next sample",
    "colour #1f77b4 for the kernel method",
]


@pytest.mark.parametrize(("line", "words"), POSITIVES)
def test_finds_history(line: str, words: str) -> None:
    hits = scan_text(line, "x.md")
    assert [h.words for h in hits] == [words]
    assert str(hits[0]) == f"x.md:1: {words}"


@pytest.mark.parametrize("line", NEGATIVES)
def test_allows_zenoh_sessions_and_lookalikes(line: str) -> None:
    assert scan_text(line) == []


def test_line_numbers_and_several_hits() -> None:
    text = "clean line\nissue 3 and the tenth session\nclean\n"
    assert [(h.line, h.words) for h in scan_text(text, "f.py")] == [
        (2, "issue 3"),
        (2, "tenth session"),
    ]


def test_command_exit_codes(tmp_path: Path) -> None:
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "a.md").write_text("A Zenoh session per node.\n")
    (tmp_path / "README.md").write_text("# x\n\nFrom the eighth session on.\n")
    (tmp_path / "docs" / "image.png").write_bytes(b"\x89PNG issue 4")  # not read: not text
    run = [sys.executable, "-m", "tools.check_words"]
    env_path = {"PYTHONPATH": str(ROOT)}
    clean = subprocess.run(
        [*run, "docs"], cwd=tmp_path, capture_output=True, text=True, env=env_path
    )
    assert (clean.returncode, clean.stdout) == (0, "")
    dirty = subprocess.run(
        [*run, "docs", "README.md"], cwd=tmp_path, capture_output=True, text=True, env=env_path
    )
    assert dirty.returncode == 1
    assert dirty.stdout == "README.md:3: eighth session\n"


def test_the_checker_reads_its_own_test_only_by_exemption() -> None:
    # The fixture above is full of hits: scanning the tests folder must not report them,
    # and scanning the file's text directly must.
    me = Path(__file__).relative_to(ROOT).as_posix()
    assert not [h for h in scan(["tests"], ROOT) if h.path == me]
    assert scan_text(Path(__file__).read_text(), me)
