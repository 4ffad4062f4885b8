"""Refuse words about how the project was made in its docs, code and tests.

The project describes what it is and does; the story of how it got there (tracker numbers,
working periods, branches, superseded trees, commits cited as history) belongs to the version
control history, where it stays true. A Zenoh session is a thing of the product and is allowed
("a Zenoh session", ``session.close()``, "sessions as context managers").

Usage::

    python -m tools.check_words [PATH ...]

Without paths it reads :data:`DEFAULT_PATHS`. Every hit is printed as ``path:line: words``;
the exit status is 1 when there is any, 0 otherwise.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

#: What ``make lint`` reads, relative to the repository's root.
DEFAULT_PATHS = (
    "README.md",
    "docs",
    "fdo",
    "agent",
    "plant",
    "netem",
    "topology",
    "tests",
    "benchmarks",
    "examples",
    "tools",
)
#: The text files read inside a folder.
SUFFIXES = frozenset({".md", ".rst", ".py", ".toml", ".txt", ".yml", ".yaml", ".cfg", ".in"})
#: Folders never read: build outputs and caches.
SKIP_DIRS = frozenset({"__pycache__", ".mypy_cache", ".ruff_cache", ".pytest_cache", "_build"})
#: The checker's own test holds the phrases it must find.
SKIP_FILES = frozenset({"tests/test_check_words.py"})

_ORDINALS = (
    "first|second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth|eleventh|twelfth|"
    "thirteenth|fourteenth|fifteenth|sixteenth|seventeenth|eighteenth|nineteenth|twentieth"
)
#: The phrases refused, each a case-insensitive regular expression.
PATTERNS: tuple[re.Pattern[str], ...] = tuple(
    re.compile(p, re.IGNORECASE)
    for p in (
        # a tracker's numbers
        r"\bissues?\s*#\s*\d+|\bissues?\s+\d+\b",
        # working periods, counted or pointed at
        rf"\b(?:{_ORDINALS}|earlier|later|previous|last|next)\s+sessions?\b",
        # "this session" as history, not a Zenoh session object doing something
        r"\bthis\s+session(?:'s)?\b(?!\s+(?:has|had|still|holds|is|opens|sees|keeps|loses|can))",
        r"\bsessions?\s*#?\d+\b",
        r"\b(?:start|end|beginning)\s+of\s+the\s+session\b",
        r"\ba\s+session\s+(?:earlier|later|before|ago)\b",
        # branches by name (a tree's or a conditional's branch is not named like this)
        r"\bbranch(?:es)?\s+`?(?:speed\w*|main|master|wt-[\w-]+|[a-z]+[-/]\w[\w./-]*|\w*\d\w*)`?",
        # superseded trees and write-ups
        r"\bpre-refactor\b",
        r"\bclosing\s+notes?\b",
        # commits cited as history: a short hash after "at", "since", "commit", "(" ...
        r"(?:\bcommits?\s+|\bat\s+|\bsince\s+|\bbefore\s+|\bafter\s+|\bfrom\s+|\()"
        r"`?(?=[0-9a-f]*\d)(?=[0-9a-f]*[a-f])[0-9a-f]{7,40}\b",
    )
)
#: A line that speaks of Zenoh speaks of its session objects.
_ZENOH = re.compile(r"zenoh", re.IGNORECASE)


@dataclass(frozen=True)
class Hit:
    """One refused phrase: where it is and its words."""

    path: str
    line: int
    words: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.words}"


def scan_text(text: str, path: str = "<text>") -> list[Hit]:
    """Every refused phrase in ``text``, in order.

    Parameters
    ----------
    text : str
        The file's content.
    path : str
        The name printed with each hit.

    Returns
    -------
    list of Hit
        One per phrase found; a line can have several.
    """
    hits = []
    for no, line in enumerate(text.splitlines(), start=1):
        zenoh = bool(_ZENOH.search(line))
        found: list[tuple[int, int, str]] = []
        for pat in PATTERNS:
            for m in pat.finditer(line):
                words = m.group(0)
                if zenoh and "session" in words.lower():
                    continue
                if not any(m.start() < b and a < m.end() for a, b, _ in found):
                    found.append((m.start(), m.end(), words))
        hits += [Hit(path, no, w.strip("`( ")) for _, _, w in sorted(found)]
    return hits


def _files(paths: Iterable[str], root: Path) -> Iterator[Path]:
    for p in paths:
        full = root / p
        if full.is_file():
            yield full
        elif full.is_dir():
            for f in sorted(full.rglob("*")):
                if (
                    f.is_file()
                    and f.suffix in SUFFIXES
                    and not SKIP_DIRS.intersection(f.relative_to(root).parts)
                ):
                    yield f


def scan(paths: Iterable[str], root: Path) -> list[Hit]:
    """Every refused phrase in the files under ``paths`` (relative to ``root``)."""
    hits = []
    for f in _files(paths, root):
        rel = f.relative_to(root).as_posix()
        if rel in SKIP_FILES:
            continue
        try:
            text = f.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue  # not text: nothing to read
        hits += scan_text(text, rel)
    return hits


def main(argv: Sequence[str] | None = None) -> int:
    """Print every hit under the given paths (or :data:`DEFAULT_PATHS`); 1 if any."""
    args = list(sys.argv[1:] if argv is None else argv)
    root = Path.cwd()
    hits = scan(args or DEFAULT_PATHS, root)
    for h in hits:
        print(h)
    if hits:
        print(f"check_words: {len(hits)} mention(s) of how the project was made", file=sys.stderr)
    return 1 if hits else 0


if __name__ == "__main__":
    sys.exit(main())
