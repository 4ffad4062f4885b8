"""Move callers of the system's fields from ``Scenario`` to ``Scenario.system``.

``python -m tools.rewrite_scenario_fields [--check] [mypy args]``

:class:`fdo.config.scenario.Scenario` holds the linear system, graph and kernel parameters in
``system`` (a :class:`fdo.agent.core.SystemSpec`). This rewrites, in place:

- ``sc.A`` into ``sc.system.A`` (likewise every field of :data:`SYSTEM_FIELDS` and the
  properties of :data:`SYSTEM_PROPERTIES`);
- ``sc.spec()`` into ``sc.system``;
- ``dataclasses.replace(sc, seed=s, duration=d)`` into
  ``dataclasses.replace(sc, duration=d, system=dataclasses.replace(sc.system, seed=s))``.

Which expressions are a ``Scenario`` is decided by the type checker, not by names: the sites
are those mypy reports (``"Scenario" has no attribute "A"``, ``Unexpected keyword argument
"seed" for "replace" of "Scenario"``), located in the file's syntax tree by their span. So it
works on any file mypy checks (``[tool.mypy] files``), and a second run finds nothing to do.
Expressions whose type mypy does not know (``Any``: an unannotated parameter) are not seen;
the tests find those. The edits are made round by round (an edit can uncover another error)
until mypy reports none of these; ``ruff format`` then lays the touched files out, and
f-string lines made too long are split in two (what is left too long is named). What the
longer types cannot give is left to the type checker: ``SystemSpec`` holds tuples where
``Scenario`` held lists (``C``, ``omega``, ``omega_bar``).
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: The fields of ``SystemSpec`` that were ``Scenario``'s own.
SYSTEM_FIELDS = (
    "A",
    "C",
    "adjacency",
    "dt",
    "t_delta",
    "tau_bar",
    "omega",
    "omega_bar",
    "interpolation",
    "reconstruction",
    "baselines",
    "seed",
    "rate",
)
#: Derived properties that belong to the system.
SYSTEM_PROPERTIES = ("n", "N", "k_delta", "D", "rate_of")
MAX_ROUNDS = 6

# path:line:col:end_line:end_col: error: message  [code]
_LINE = re.compile(
    r"^(?P<path>[^:]+\.py):(?P<l>\d+):(?P<c>\d+):(?P<el>\d+):(?P<ec>\d+): error: (?P<msg>.*)$"
)
_ATTR = re.compile(r'"Scenario"(?: of "[^"]*")? has no attribute "(?P<name>\w+)"')
_REPLACE = re.compile(r'Unexpected keyword argument "(?P<name>\w+)" for "replace" of "Scenario"')


@dataclass(frozen=True)
class Site:
    """One error of mypy's: what it is and where (1-based lines, 0-based columns, end
    exclusive, as :mod:`ast` counts them)."""

    kind: str  # "attr" | "replace"
    name: str
    start: tuple[int, int]
    end: tuple[int, int]


def sites(mypy_args: list[str]) -> dict[Path, list[Site]]:
    """The sites mypy reports, by file (through tools.typecheck: the checkout's file names)."""
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "tools.typecheck",
            "--show-column-numbers",
            "--show-error-end",
            "--no-error-summary",
            "--hide-error-context",
            "--no-pretty",
            *mypy_args,
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    out: dict[Path, list[Site]] = defaultdict(list)
    for line in r.stdout.splitlines():
        m = _LINE.match(line)
        if not m:
            continue
        start = (int(m["l"]), int(m["c"]) - 1)
        end = (int(m["el"]), int(m["ec"]))
        if (a := _ATTR.search(m["msg"])) and (
            a["name"] in SYSTEM_FIELDS + SYSTEM_PROPERTIES or a["name"] == "spec"
        ):
            out[ROOT / m["path"]].append(Site("attr", a["name"], start, end))
        elif (rp := _REPLACE.search(m["msg"])) and rp["name"] in SYSTEM_FIELDS:
            out[ROOT / m["path"]].append(Site("replace", rp["name"], start, end))
    return out


def _offsets(text: str) -> list[int]:
    """The offset in ``text`` of each line's start (index 0 for line 1)."""
    starts = [0]
    for line in text.splitlines(keepends=True):
        starts.append(starts[-1] + len(line))
    return starts


def _span(node: ast.AST) -> tuple[tuple[int, int], tuple[int, int]]:
    return (
        (getattr(node, "lineno", 0), getattr(node, "col_offset", 0)),
        (getattr(node, "end_lineno", 0) or 0, getattr(node, "end_col_offset", 0) or 0),
    )


def _byte_to_char(line: str, col: int) -> int:
    """``ast`` columns count UTF-8 bytes; string slicing counts characters."""
    return len(line.encode("utf-8")[:col].decode("utf-8", errors="ignore"))


def edits_for(text: str, found: list[Site]) -> list[tuple[int, int, str]]:
    """The text edits ``(start, end, replacement)`` (character offsets) for one file."""
    tree = ast.parse(text)
    lines = text.splitlines(keepends=True)
    starts = _offsets(text)

    def off(pos: tuple[int, int]) -> int:
        ln, col = pos
        return starts[ln - 1] + _byte_to_char(lines[ln - 1], col)

    def seg(node: ast.AST) -> str:
        a, b = _span(node)
        return text[off(a) : off(b)]

    attrs = {(n.attr, *_span(n)): n for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    calls = {_span(n): n for n in ast.walk(tree) if isinstance(n, ast.Call)}
    parents = {c: p for p in ast.walk(tree) for c in ast.iter_child_nodes(p)}
    out: list[tuple[int, int, str]] = []
    replaces: dict[tuple[tuple[int, int], tuple[int, int]], ast.Call] = {}
    for s in found:
        if s.kind == "attr":
            node = attrs.get((s.name, s.start, s.end))
            if node is None:
                continue
            if s.name == "spec":
                call = parents.get(node)
                if isinstance(call, ast.Call) and call.func is node and not call.args:
                    a, b = _span(call)
                    out.append((off(a), off(b), seg(node.value) + ".system"))
                continue
            at = off(_span(node.value)[1])
            out.append((at, at, ".system"))
        elif (call := calls.get((s.start, s.end))) is not None:
            replaces[(s.start, s.end)] = call
    for (a, b), call in replaces.items():
        new = _replace_call(call, seg)
        if new is not None:
            out.append((off(a), off(b), new))
    return out


def _replace_call(call: ast.Call, seg: Callable[[ast.AST], str]) -> str | None:
    """``replace(E, ...)`` with the system's keywords moved into ``system=replace(E.system,
    ...)``; ``E`` is evaluated once (bound by ``:=`` unless it is a name or attribute)."""
    if len(call.args) != 1 or isinstance(call.args[0], ast.Starred):
        return None
    target = call.args[0]
    moved = [k for k in call.keywords if k.arg in SYSTEM_FIELDS]
    if not moved:
        return None
    kept = [k for k in call.keywords if k not in moved and k.arg != "system"]
    own = next((k for k in call.keywords if k.arg == "system"), None)
    func = seg(call.func)
    simple = target
    while isinstance(simple, ast.Attribute):
        simple = simple.value
    if isinstance(simple, ast.Name):
        first = ref = seg(target)
    else:
        ref = "sc_"
        first = f"({ref} := {seg(target)})"
    base = seg(own.value) if own is not None else f"{ref}.system"
    inner = ", ".join(f"{k.arg}={seg(k.value)}" for k in moved)
    args = [first, *(f"{k.arg}={seg(k.value)}" if k.arg else f"**{seg(k.value)}" for k in kept)]
    args.append(f"system={func}({base}, {inner})")
    return f"{func}({', '.join(args)})"


def apply(path: Path, found: list[Site]) -> bool:
    """Make the edits in ``path``; whether it changed."""
    text = path.read_text()
    edits = sorted(set(edits_for(text, found)), reverse=True)
    for a, b, new in edits:
        text = text[:a] + new + text[b:]
    if edits:
        path.write_text(text)
    return bool(edits)


#: ``[tool.ruff] line-length``.
LINE_LENGTH = 100
_FSTRING_LINE = re.compile(r'(?P<indent>\s*)f"(?P<body>(?:[^"\\]|\\.)*)"(?P<tail>,?)')


def _split_fstring(line: str) -> list[str] | None:
    """A too long line that is one f-string piece (inside brackets), as two pieces split at a
    space outside the placeholders; None where it is not such a line."""
    m = _FSTRING_LINE.fullmatch(line)
    if m is None:
        return None
    indent, body = m["indent"], m["body"]
    room = LINE_LENGTH - len(indent) - len('f""')
    depth, cut = 0, -1
    for k, ch in enumerate(body[:room]):
        depth += {"{": 1, "}": -1}.get(ch, 0)
        if ch == " " and depth == 0:
            cut = k + 1
    if cut <= 0:
        return None

    def piece(text: str) -> str:
        return ("f" if "{" in text else "") + f'"{text}"'

    return [indent + piece(body[:cut]), indent + piece(body[cut:]) + m["tail"]]


def shorten(path: Path) -> list[int]:
    """Split the f-string lines of ``path`` that the rewrite made too long (ruff format leaves
    strings alone); the numbers of the long lines left."""
    lines = path.read_text().splitlines()
    out: list[str] = []
    left: list[int] = []
    for line in lines:
        ours = ".system" in line
        while ours and len(line) > LINE_LENGTH and (parts := _split_fstring(line)) is not None:
            out.append(parts[0])
            line = parts[1]
        if ours and len(line) > LINE_LENGTH:
            left.append(len(out) + 1)
        out.append(line)
    path.write_text("\n".join(out) + "\n")
    return left


def main(argv: list[str]) -> int:
    check = "--check" in argv
    mypy_args = [a for a in argv if a != "--check"]
    touched: set[Path] = set()
    for _ in range(MAX_ROUNDS):
        found = sites(mypy_args)
        if check:
            for p, ss in sorted(found.items()):
                for s in ss:
                    print(f"{p.relative_to(ROOT)}:{s.start[0]}: {s.kind} {s.name}")
            return 1 if found else 0
        changed = {p for p, ss in found.items() if apply(p, ss)}
        if not changed:
            break
        touched |= changed
    files = sorted(str(p.relative_to(ROOT)) for p in touched)
    if files:
        subprocess.run([sys.executable, "-m", "ruff", "format", "--quiet", *files], cwd=ROOT)
    for f in files:
        long = shorten(ROOT / f)
        print(f + "".join(f"\n{f}:{ln}: too long: shorten by hand" for ln in long))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
