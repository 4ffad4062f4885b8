"""An optional compiled build of the per-sample path (mypyc), used only with its own sources.

The modules of :data:`MODULES` (the estimator cores, the delivery runtime, the wire and the
agent's framing) run each sample of every agent. Compiled by mypyc into C extensions they
compute the same floating-point operations in the same order, so a run is bit-identical to
the pure-Python one; what changes is the interpreter's overhead per call.

Build it (a C compiler, Python's headers, mypy and setuptools; about a minute)::

    make fast                      # or: fdo compiled build

Nothing else is needed to use it: ``import fdo`` looks for a build in :func:`build_dir`
(``fdo/_compiled`` beside the package, or ``$FDO_COMPILED_DIR``) and imports the compiled
modules from it only if it was built by this Python from exactly these sources. Any edit
to any file of the package makes the build stale: the pure-Python modules are imported,
with one line on standard error, until it is built again. Because a build is never mixed
with other sources, an edited module is never shadowed by an old extension, and a compiled
module never calls into an old copy of another. ``FDO_COMPILED=0`` ignores any build.

``fdo compiled status`` says whether a build is used and why not; ``fdo compiled clean``
removes it. :func:`active` tells a program which it runs (``metrics.json`` records :func:`core`).
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import re
import sys
import sysconfig
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

__all__ = [
    "MODULES",
    "Build",
    "BuildError",
    "active",
    "build",
    "build_dir",
    "clean",
    "core",
    "status",
    "use",
]

#: The modules compiled: what every sample of every agent runs, in both engines.
MODULES = (
    "fdo.agent.core",
    "fdo.agent.fixed_time",
    "fdo.agent.kernel",
    "fdo.engine.badmsg",
    "fdo.engine.bus",
    "fdo.engine.driver",
    "fdo.engine.epoch_driver",
    "fdo.engine.hops",
    "fdo.engine.parallel",
    "fdo.engine.runtime",
    "fdo.engine.traffic",
    "fdo.engine.wire",
    "fdo.net.lookahead",
    "fdo.net.nodes.agent",
    "fdo.net.nodes.held",
    "fdo.net.protocol",
)

PACKAGE = Path(__file__).resolve().parent
MANIFEST = "manifest.json"
EXT = sysconfig.get_config_var("EXT_SUFFIX") or ".so"

# What the type checker is told about the untyped libraries (pyproject.toml's overrides):
# mypyc type-checks the whole package before it compiles.
_MYPY_INI = """[mypy]
python_version = {version}
[mypy-zenoh,zenoh.*,matplotlib,matplotlib.*,msgpack,msgpack.*,scipy,scipy.*]
ignore_missing_imports = True
"""

_SETUP = """from setuptools import setup
from mypyc.build import mypycify

setup(name="fdo-compiled", ext_modules=mypycify(["--config-file", "mypy.ini", *{files!r}],
      opt_level="3"), py_modules=[], packages=[])
"""


class BuildError(RuntimeError):
    """The compiled build could not be made (the message says what is missing).

    ``detail`` holds the compiler's whole output where there was one (``fdo --debug`` shows it).
    """

    def __init__(self, message: str, detail: str = "") -> None:
        super().__init__(message)
        self.detail = detail


_ERROR_LINE = re.compile(r"^(?P<path>[\w./-]+\.py):(?P<line>\d+):(?:\d+:)? error: (?P<msg>.*)$")


def failure_summary(output: str) -> str:
    """One line naming the first module mypyc (or its type check) failed in, and what it said.

    ``output`` is the build's standard output and error together; without a ``path:line: error:``
    line in it, the last line of the output is given instead.
    """
    errors = [m for line in output.splitlines() if (m := _ERROR_LINE.match(line.strip()))]
    if not errors:
        lines = output.strip().splitlines()
        return lines[-1] if lines else "no output"
    first = errors[0]
    module = first["path"].removesuffix(".py").replace("/", ".")
    msg = first["msg"] if len(first["msg"]) <= 160 else first["msg"][:157] + "..."
    more = f" ({len(errors)} errors in all)" if len(errors) > 1 else ""
    return f"{module}, line {first['line']}: {msg}{more}"


@dataclass(frozen=True)
class Build:
    """A build on disk: where it is, whether :func:`use` may import it, and why (not)."""

    path: Path
    usable: bool
    reason: str


def build_dir() -> Path:
    """Where the build lives: ``$FDO_COMPILED_DIR``, or ``_compiled`` in the package."""
    env = os.environ.get("FDO_COMPILED_DIR")
    return Path(env) if env else PACKAGE / "_compiled"


#: The subpackages kept outside ``fdo/`` in a checkout (the design's top-level folders,
#: mapped by pyproject.toml's ``package-dir``); in an installed wheel they lie inside it.
OUTSIDE = ("fdo.agent", "fdo.plant", "fdo.netem", "fdo.topology")


def source_tree() -> dict[str, Path]:
    """Every ``.py`` file of the package: its path in the package tree (``fdo/agent/kernel.py``)
    and where it lies (``agent/kernel.py`` in a checkout, the same in a wheel).

    The subpackages are located without being imported (their specs only), so this works
    before :func:`use` has put the compiled modules in place.
    """
    roots = {Path("fdo"): PACKAGE}
    for name in OUTSIDE:
        spec = importlib.util.find_spec(name)
        locs = list(spec.submodule_search_locations or []) if spec is not None else []
        if locs and not Path(locs[0]).resolve().is_relative_to(PACKAGE):
            roots[Path(*name.split("."))] = Path(locs[0]).resolve()
    out: dict[str, Path] = {}
    for rel, root in roots.items():
        for d, dirs, files in os.walk(root):
            dirs[:] = sorted(x for x in dirs if x not in ("__pycache__", "_compiled"))
            for f in files:
                if f.endswith(".py"):
                    p = Path(d) / f
                    out[(rel / p.relative_to(root)).as_posix()] = p
    return dict(sorted(out.items()))


def stage(dest: Path) -> dict[str, Path]:
    """The package's sources laid out under ``dest`` as the wheel lays them (``dest/fdo/...``),
    as hard links where the file system allows (copies elsewhere); returns what
    :func:`source_tree` gave. What mypy and mypyc read: they follow file paths, not
    ``package-dir``."""
    import shutil

    tree = source_tree()
    for rel, p in tree.items():
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        if target.exists():
            if target.stat().st_ino == p.stat().st_ino:
                continue
            target.unlink()
        try:
            os.link(p, target)
        except OSError:
            shutil.copy2(p, target)
    return tree


def _stats(tree: dict[str, Path]) -> dict[str, list[int]]:
    return {rel: [(s := p.stat()).st_size, s.st_mtime_ns] for rel, p in tree.items()}


def _fingerprint(tree: dict[str, Path]) -> str:
    h = hashlib.sha256()
    for rel, p in tree.items():
        h.update(rel.removeprefix("fdo/").encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


def _check(path: Path) -> tuple[Build, dict[str, object]]:
    meta: dict[str, object] = {}
    man = path / MANIFEST
    if not man.is_file():
        return Build(path, False, f"no build in {path}"), meta
    try:
        meta = json.loads(man.read_text())
        if meta.get("python") != sys.implementation.cache_tag or meta.get("ext") != EXT:
            return Build(path, False, f"built for another Python ({meta.get('python')})"), meta
        tree = source_tree()
        if meta.get("stats") != _stats(tree) and meta.get("sources") != _fingerprint(tree):
            return Build(path, False, "built from other sources (a file of fdo changed)"), meta
        files = meta.get("files")
        if not isinstance(files, dict) or not all(
            (path / str(f)).is_file() for f in files.values()
        ):
            return Build(path, False, "a compiled file is missing"), meta
    except (OSError, ValueError, TypeError) as e:
        return Build(path, False, f"unreadable manifest ({e})"), meta
    return Build(path, True, f"compiled, built {meta.get('built')}"), meta


def _found() -> tuple[Build, dict[str, object] | None]:
    """The build in :func:`build_dir` and its manifest (``None``: ignored, FDO_COMPILED=0)."""
    if os.environ.get("FDO_COMPILED") == "0":
        return Build(build_dir(), False, "FDO_COMPILED=0"), None
    return _check(build_dir())


def status() -> Build:
    """The build in :func:`build_dir`, and whether :func:`use` would import it."""
    return _found()[0]


class _Finder(importlib.abc.MetaPathFinder):
    """Imports the named modules from their compiled files, and nothing else."""

    def __init__(self, files: dict[str, Path]) -> None:
        self.files = files

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        file = self.files.get(fullname)
        if file is None:
            return None
        loader = importlib.machinery.ExtensionFileLoader(fullname, str(file))
        return importlib.util.spec_from_file_location(fullname, file, loader=loader)


_used: Build | None = None


def use() -> Build:
    """Import :data:`MODULES` from the build if it is usable (``import fdo`` calls this).

    A stale build is reported once on standard error; a missing one silently means pure
    Python. Modules imported before this call stay as they are.
    """
    global _used
    if _used is not None:
        return _used
    b, meta = _found()
    files = meta.get("files") if meta is not None else None
    if b.usable and isinstance(files, dict):
        sys.meta_path.insert(0, _Finder({m: b.path / str(f) for m, f in files.items()}))
    elif meta is not None and (b.path / MANIFEST).exists():  # not when FDO_COMPILED=0
        print(
            f"fdo: not using the compiled core in {b.path}: {b.reason}; pure Python "
            "(rebuild it: make fast, or fdo compiled build)",
            file=sys.stderr,
        )
    _used = b
    return b


def active() -> bool:
    """Whether this process runs the compiled modules (the runtime's own file says)."""
    from fdo.engine import runtime

    return not str(getattr(runtime, "__file__", "")).endswith(".py")


def core() -> str:
    """What this process runs, as metrics.json's ``core`` says it: ``"compiled"`` or
    ``"python"``."""
    return "compiled" if active() else "python"


def build(out: Path | None = None) -> Build:
    """Compile :data:`MODULES` from the package's current sources into ``out``.

    The sources are copied (links resolved) to a scratch directory and built there with
    ``setup.py build_ext --inplace``, so nothing is written beside the sources; ``out``
    (default :func:`build_dir`) is replaced only when the build succeeded.
    """
    import shutil
    import subprocess
    import tempfile
    import time

    out = out or build_dir()
    if shutil.which(os.environ.get("CC", "cc")) is None:
        raise BuildError("no C compiler: install one (Debian: apt-get install gcc)")
    if not (Path(sysconfig.get_paths()["include"]) / "Python.h").is_file():
        raise BuildError("no Python.h: install Python's headers (Debian: python3-dev)")
    for mod in ("mypyc", "setuptools"):
        if importlib.util.find_spec(mod) is None:
            raise BuildError(f"no {mod}: pip install 'fdo[fast]' (mypy and setuptools)")
    tree = source_tree()
    before = _stats(tree)
    fingerprint = _fingerprint(tree)
    with tempfile.TemporaryDirectory(prefix="fdo-compiled-") as tmp:
        src = Path(tmp)
        for rel, p in tree.items():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(p, src / rel)
        files = [str(Path(*m.split(".")).with_suffix(".py")) for m in MODULES]
        (src / "mypy.ini").write_text(
            _MYPY_INI.format(version="{}.{}".format(*sys.version_info[:2]))
        )
        (src / "setup.py").write_text(_SETUP.format(files=files))
        t0 = time.monotonic()
        done = subprocess.run(
            [sys.executable, "setup.py", "build_ext", "--inplace"],
            cwd=src,
            capture_output=True,
            text=True,
            env={**os.environ, "FDO_COMPILED": "0"},
        )
        if done.returncode != 0:
            output = done.stdout + done.stderr
            raise BuildError(
                f"mypyc failed in {failure_summary(output)}; fdo runs pure Python as before "
                "(fix the module or install the locked toolchain: make setup; "
                "fdo --debug compiled build shows mypyc's output)",
                detail=output,
            )
        groups = [p.name for p in src.glob(f"*__mypyc{EXT}")]
        if len(groups) != 1:
            raise BuildError(f"expected one mypyc library in the build, found {groups}")
        new = out.with_name(out.name + ".new")
        shutil.rmtree(new, ignore_errors=True)
        new.mkdir(parents=True)
        names = {groups[0][: -len(EXT)]: groups[0]}
        names |= {m: str(Path(*m.split("."))) + EXT for m in MODULES}
        for f in names.values():
            (new / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src / f, new / f)
    if _stats(source_tree()) != before:
        shutil.rmtree(new, ignore_errors=True)
        raise BuildError("the sources changed while they were being compiled: build again")
    manifest = {
        "python": sys.implementation.cache_tag,
        "ext": EXT,
        "sources": fingerprint,
        "stats": before,
        "files": names,
        "built": time.strftime("%Y-%m-%d %H:%M:%S"),
        "seconds": round(time.monotonic() - t0, 1),
    }
    (new / MANIFEST).write_text(json.dumps(manifest, indent=1))
    shutil.rmtree(out, ignore_errors=True)
    new.rename(out)
    return _check(out)[0]


def clean(out: Path | None = None) -> bool:
    """Remove the build; whether there was one."""
    import shutil

    out = out or build_dir()
    had = out.exists()
    shutil.rmtree(out, ignore_errors=True)
    return had
