"""The optional compiled per-sample path (fdo/compiled.py): the same bits, only with its sources.

One real mypyc build (about a minute) into a scratch directory, used through
``FDO_COMPILED_DIR`` by fresh processes: ``fdo simulate`` (one process and two workers) and a
virtual-clock swarm must give the pure-Python estimates to the bit, and say they ran
compiled. A build whose manifest does not match these sources, this Python or its files is
never imported, and says why once.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fdo import compiled
from fdo.net.launcher import SwarmOptions, swarm_up
from tests.helpers import ROOT, short_file

FDO = Path(sys.executable).parent / "fdo"

_PROBE = (
    "import fdo, fdo.compiled as c, fdo.engine.runtime as r; "
    "print(c.active(), r.__file__, c.status().reason)"
)


def _env(build: Path | None, **more: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("FDO_COMPILED")}
    env["FDO_COMPILED_DIR"] = str(build) if build is not None else "/nonexistent/fdo-build"
    return env | more


def _probe(build: Path | None, **more: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", _PROBE], capture_output=True, text=True, env=_env(build, **more)
    )


def _manifest(path: Path, **change: object) -> Path:
    """A manifest for these sources and this Python (``change``: fields made wrong)."""
    path.mkdir(parents=True, exist_ok=True)
    m: dict[str, object] = {
        "python": sys.implementation.cache_tag,
        "ext": compiled.EXT,
        "sources": compiled._fingerprint(compiled.source_tree()),
        "stats": compiled._stats(compiled.source_tree()),
        "files": {},
        "built": "test",
    }
    m |= change
    (path / compiled.MANIFEST).write_text(json.dumps(m))
    return path


def test_no_build_is_pure_python_and_silent() -> None:
    r = _probe(None)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[0] == "False" and r.stdout.split()[1].endswith("runtime.py")
    assert r.stderr == ""


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"sources": "0" * 64, "stats": {}}, "built from other sources"),
        ({"python": "cpython-0"}, "built for another Python"),
        ({"files": {"fdo.engine.runtime": "fdo/engine/runtime.so"}}, "a compiled file is missing"),
    ],
)
def test_a_build_that_does_not_match_is_not_imported(
    tmp_path: Path, change: dict[str, object], reason: str
) -> None:
    b = _manifest(tmp_path / "b", **change)
    r = _probe(b)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[0] == "False" and r.stdout.split()[1].endswith("runtime.py")
    assert reason in r.stdout
    # One line on stderr, naming the build and the way out.
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and str(b) in lines[0] and reason in lines[0]
    assert "fdo compiled build" in lines[0]


def test_sources_are_compared_by_content_when_their_times_differ(tmp_path: Path) -> None:
    touched = {f: [size, t + 1] for f, (size, t) in compiled._stats(compiled.source_tree()).items()}
    # The same bytes with other times (a fresh checkout of the same commit): usable.
    assert compiled._check(_manifest(tmp_path / "b", stats=touched))[0].usable
    # Other bytes: not, whatever the times say.
    other = compiled._check(_manifest(tmp_path / "c", stats=touched, sources="f" * 64))[0]
    assert not other.usable and "other sources" in other.reason


def test_fdo_compiled_0_ignores_any_build(tmp_path: Path) -> None:
    r = _probe(_manifest(tmp_path / "b", python="cpython-0"), FDO_COMPILED="0")
    assert r.stdout.split()[0] == "False" and "FDO_COMPILED=0" in r.stdout
    assert r.stderr == ""


def test_build_without_a_compiler_is_one_clear_line(tmp_path: Path) -> None:
    r = subprocess.run(
        [str(FDO), "compiled", "build"],
        capture_output=True,
        text=True,
        env=_env(tmp_path / "b", CC="/nonexistent/cc"),
    )
    assert r.returncode == 1
    assert r.stderr.strip() == (
        "fdo: error: compiled build: no C compiler: install one (Debian: apt-get install gcc)"
    )
    assert not (tmp_path / "b").exists()


def test_a_failed_build_is_summed_up_by_its_first_module(tmp_path: Path) -> None:
    """What mypy prints for two type errors in a module: the summary names the module, the
    first error's line and what it said, and how many there were."""
    pkg = tmp_path / "fdo" / "agent"
    pkg.mkdir(parents=True)
    for d in (tmp_path / "fdo", pkg):
        (d / "__init__.py").write_text("")
    (pkg / "bad.py").write_text("x: int = 'a'\n\ny: str = 1\n")
    r = subprocess.run(
        [sys.executable, "-m", "mypy", "--no-incremental", "fdo/agent/bad.py"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert r.returncode == 1
    line = compiled.failure_summary(r.stdout + r.stderr)
    assert line.startswith("fdo.agent.bad, line 1: Incompatible types in assignment"), line
    assert line.endswith("(2 errors in all)")
    assert "\n" not in line
    assert compiled.failure_summary("gcc: fatal error\nerror: command failed\n") == (
        "error: command failed"
    )


@pytest.fixture(scope="module")
def build(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if shutil.which("cc") is None:
        pytest.skip("no C compiler on this machine")
    out = tmp_path_factory.mktemp("compiled") / "build"
    r = subprocess.run(
        [str(FDO), "compiled", "build"], capture_output=True, text=True, env=_env(out), timeout=600
    )
    assert r.returncode == 0, r.stdout + r.stderr
    return out


def test_the_build_is_imported_for_every_compiled_module(build: Path) -> None:
    names = ",".join(repr(m) for m in compiled.MODULES)
    code = (
        f"import importlib, fdo; print([importlib.import_module(m).__file__ for m in ({names},)])"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(build)
    )
    assert r.returncode == 0 and r.stderr == "", r.stderr
    files = eval(r.stdout)  # a list of str printed by the child
    assert len(files) == len(compiled.MODULES)
    assert all(f.startswith(str(build)) and f.endswith(compiled.EXT) for f in files)
    assert (
        "used: compiled"
        in subprocess.run(
            [str(FDO), "compiled", "status"], capture_output=True, text=True, env=_env(build)
        ).stdout
    )


def _simulate(sc: Path, out: Path, env: dict[str, str], *more: str) -> dict[str, np.ndarray]:
    r = subprocess.run(
        [str(FDO), "simulate", str(sc), "--out", str(out), "--no-figures", *more],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    return dict(np.load(out / "trace.npz"))


def _same_bits(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].tobytes() == b[k].tobytes(), k


@pytest.mark.parametrize("workers", ["1", "2"])
def test_simulate_compiled_is_pure_python_to_the_bit(
    build: Path, tmp_path: Path, workers: str
) -> None:
    sc = short_file(tmp_path, "ring-multihop", 2.0)
    assert sc.path is not None
    fast = _simulate(sc.path, tmp_path / "fast", _env(build), "--workers", workers)
    pure = _simulate(sc.path, tmp_path / "pure", _env(None))
    _same_bits(fast, pure)
    assert np.isfinite(fast["xhat"][:, sc.K - 1]).all()
    mf = json.loads((tmp_path / "fast" / "metrics.json").read_text())
    mp = json.loads((tmp_path / "pure" / "metrics.json").read_text())
    assert (mf["core"], mp["core"]) == ("compiled", "python")
    for m in (mf, mp):
        del m["core"], m["wall_seconds"]
    assert mf == mp


def test_a_virtual_swarm_of_compiled_agents_is_simulate_to_the_bit(
    build: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sc = short_file(tmp_path, "paper", 2.0)
    assert sc.path is not None
    pure = _simulate(sc.path, tmp_path / "pure", _env(None))  # a process of pure Python
    monkeypatch.setenv("FDO_COMPILED_DIR", str(build))
    monkeypatch.delenv("FDO_COMPILED", raising=False)
    m = swarm_up(sc, tmp_path / "run", SwarmOptions(figures=False)).to_dict()
    assert m["core"] == "compiled"
    assert {a["process"]["core"] for a in m["agents"]} == {"compiled"}
    tr = np.load(tmp_path / "run" / "trace.npz")
    assert tr["xhat"].tobytes() == pure["xhat"].tobytes()


def test_the_manifest_fingerprints_the_package_that_is_imported(build: Path) -> None:
    man = json.loads((build / compiled.MANIFEST).read_text())
    assert (ROOT / "fdo").resolve() == compiled.PACKAGE
    assert man["sources"] == compiled._fingerprint(compiled.source_tree())
    # The compiled modules and the one library mypyc puts them in.
    (lib,) = set(man["files"]) - set(compiled.MODULES)
    assert lib.endswith("__mypyc") and set(compiled.MODULES) <= set(man["files"])
