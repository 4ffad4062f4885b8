"""``fdo compose SCENARIO --run``: one container run from start to finish, on a Docker engine.

Build the image if needed, bring the stack up detached (compose on one host, or ``docker
stack deploy`` on a swarm), follow its containers, wait for the recorder, copy its run
directory out, and tear everything down: after success, after a failure, and after Ctrl-C or
SIGTERM. The exit code is the recorder's.

Detached, not ``up --exit-code-from recorder``: that implies ``--abort-on-container-exit``,
and Compose v1 then stops the whole stack when the *first* container exits (an agent that
has finished, for instance), possibly before the recorder has written anything.

Only the ``docker`` command line is used (no Docker SDK): ``docker compose`` (v2) or
``docker-compose`` (v1), whichever is installed, ``docker build``, ``ps``, ``cp``, ``stack``.
"""

from __future__ import annotations

import base64
import contextlib
import hashlib
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fdo.config.design import design, method_for
from fdo.config.scenario import Scenario, load_scenario
from fdo.engine.clock import Clock
from fdo.engine.membership import failover
from fdo.errors import InputError, Interrupted, RunError
from fdo.net.compose import (
    RUN_DIR,
    _emit,
    compose_yaml,
    project_name,
    run_id_default,
    stack_dict,
)
from fdo.net.launcher import sigterm_interrupts

IMAGE = "fdo:0.1.0"
#: Folders and files of a checkout that make the image (the build context).
CONTEXT_SKIP = {".git", ".venv", "runs", "build", "wheels", "docs", "tests", "benchmarks"}


@dataclass
class RunOptions:
    """What ``fdo compose --run`` takes besides the scenario and the output directory."""

    image: str = IMAGE
    base: str | None = None  # --build-arg BASE (the Dockerfile's default otherwise)
    wheels: Path | None = None  # a wheelhouse: the build runs offline (--network none)
    rebuild: bool = False  # build even if the image exists
    run: str | None = None
    clock: str = "virtual"
    method: str = "kernel"
    timeout: float = 600.0
    env: dict[str, str] = field(default_factory=dict)  # more FDO_* for the stack


@dataclass
class Engine:
    """The ``docker`` command and the compose command that goes with it (None: not needed)."""

    docker: str
    compose: list[str] | None


def _run(argv: list[str], timeout: float = 120, env: dict[str, str] | None = None) -> Any:
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, env=env)


def _last_line(text: str) -> str:
    lines = [ln.strip() for ln in text.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else "no output"


def find_engine(compose: bool = True) -> Engine:
    """The docker command, checked to reach an engine; with ``compose``, a compose command too.

    Raises InputError (one line, exit 2) when there is no docker command, no engine answers,
    or neither ``docker compose`` nor ``docker-compose`` is installed.
    """
    docker = shutil.which("docker")
    if docker is None:
        raise InputError("no docker command (Debian: apt-get install docker.io)", field="--run")
    try:
        r = _run([docker, "info", "--format", "{{.ServerVersion}}"], timeout=30)
    except subprocess.TimeoutExpired:
        msg = "no Docker engine answers (docker info timed out)"
        raise InputError(msg, field="--run") from None
    if r.returncode != 0:
        msg = f"no Docker engine answers ({_last_line(r.stderr)})"
        raise InputError(msg, field="--run")
    if not compose:
        return Engine(docker, None)
    if _run([docker, "compose", "version"], timeout=30).returncode == 0:
        return Engine(docker, [docker, "compose"])
    v1 = shutil.which("docker-compose")
    if v1 is not None:
        return Engine(docker, [v1])
    msg = "neither `docker compose` nor `docker-compose` is installed (Debian: docker-compose)"
    raise InputError(msg, field="--run")


def source_root() -> Path | None:
    """The checkout this package runs from, if it holds the Dockerfile (None for a wheel)."""
    import fdo

    root = Path(fdo.__file__).resolve().parent.parent
    return root if (root / "Dockerfile").is_file() and (root / "pyproject.toml").is_file() else None


def say(msg: str) -> None:
    print(f"fdo: {msg}", file=sys.stderr, flush=True)


def ensure_image(eng: Engine, opts: RunOptions) -> None:
    """Build ``opts.image`` from the checkout unless it exists (or always, with ``rebuild``).

    The build context is a copy of the checkout's sources plus, with ``opts.wheels``, the
    wheelhouse as ``wheels/``; with a wheelhouse the build has no network at all.
    """
    have = _run([eng.docker, "image", "inspect", opts.image], timeout=60).returncode == 0
    if have and not opts.rebuild:
        return
    root = source_root()
    if root is None:
        msg = f"image {opts.image} not found, and no checkout with a Dockerfile to build it"
        raise InputError(msg, field="--image")
    if opts.wheels is not None and not any(opts.wheels.glob("setuptools-*.whl")):
        msg = "no setuptools wheel to build fdo (make it: pip wheel . 'setuptools>=77' -w DIR)"
        raise InputError(msg, field="--wheels", source=str(opts.wheels))
    with tempfile.TemporaryDirectory(prefix="fdo-build-") as tmp:
        ctx = Path(tmp) / "ctx"
        shutil.copytree(
            root,
            ctx,
            ignore=lambda d, names: (
                [n for n in names if n in CONTEXT_SKIP or n == "__pycache__"]
                if Path(d) == root
                else [n for n in names if n == "__pycache__"]
            ),
        )
        argv = [eng.docker, "build", "-t", opts.image]
        if opts.base:
            argv += ["--build-arg", f"BASE={opts.base}"]
        if opts.wheels is not None:
            (ctx / "wheels").mkdir()
            strip = shutil.which("strip")
            t0 = time.time()
            saved = cached = 0
            for w in opts.wheels.glob("*.whl"):
                if w.name.startswith("fdo-"):
                    continue  # fdo is built from the sources in the context, never a stale wheel
                if strip is not None:
                    w, n = _stripped(w, strip)
                    saved += n or 0
                    cached += n is None
                try:
                    os.link(w, ctx / "wheels" / w.name)
                except OSError:
                    shutil.copy2(w, ctx / "wheels" / w.name)
            if strip is not None:
                took = time.time() - t0
                say(f"wheels stripped in {took:.0f} s: {saved / 1e6:.0f} MB less, {cached} cached")
            argv += ["--network", "none"]
        say(f"building image {opts.image} ({'offline, wheelhouse' if opts.wheels else 'online'})")
        t0 = time.time()
        r = _run([*argv, str(ctx)], timeout=1800)
        if r.returncode != 0:
            tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-15:])
            raise RunError(f"docker build failed:\n{tail}")
        say(f"image {opts.image} built in {time.time() - t0:.0f} s")


def _stripped(w: Path, strip: str) -> tuple[Path, int | None]:
    """Wheel ``w`` stripped (:func:`strip_wheel`), cached in the wheelhouse's ``.stripped/``
    while it is newer than ``w``; and the bytes it saved (None when cached)."""
    out = w.parent / ".stripped" / w.name
    if out.exists() and out.stat().st_mtime >= w.stat().st_mtime:
        return out, None
    out.parent.mkdir(exist_ok=True)
    tmp = out.with_suffix(".part")
    saved = strip_wheel(w, tmp, strip)
    tmp.replace(out)
    return out, saved


def _record_line(name: str, data: bytes) -> str:
    """A wheel RECORD row: ``path,sha256=<urlsafe base64, unpadded>,size`` (PEP 376/427)."""
    digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
    return f"{name},sha256={digest},{len(data)}"


def strip_wheel(src: Path, dst: Path, strip: str) -> int:
    """Copy wheel ``src`` to ``dst`` with its shared objects stripped; bytes saved (installed).

    ``strip --strip-unneeded`` drops the symbol tables and debug sections that nothing loads
    at run time (the dynamic symbols stay). Manylinux wheels ship their extension modules
    unstripped: 23 MB of the image's venv (zenoh, scipy, numpy, cryptography). The libraries
    auditwheel vendored (``<name>.libs/``, the OpenBLAS copies among them) are left alone:
    patchelf rewrote their program headers, and strip then writes a file the loader refuses
    ("ELF load command address/offset not page-aligned"). The host does it because neither
    base image has binutils offline; RECORD is rewritten with the new hashes, so the wheel
    stays valid. A wheel without shared objects to strip is copied as it is.
    """
    with zipfile.ZipFile(src) as z:
        infos = z.infolist()
        sos = [
            i
            for i in infos
            if ".so" in Path(i.filename).name and not Path(i.filename).parts[0].endswith(".libs")
        ]
        if not sos:
            shutil.copy2(src, dst)
            return 0
        record = next(i.filename for i in infos if i.filename.endswith(".dist-info/RECORD"))
        with tempfile.TemporaryDirectory(prefix="fdo-strip-") as tmp:
            paths = []
            for n, i in enumerate(sos):
                p = Path(tmp) / f"{n}.so"
                p.write_bytes(z.read(i))
                paths.append(p)
            # Not every .so-named member is an ELF strip understands: those stay as they are.
            _run([strip, "--strip-unneeded", *map(str, paths)], timeout=600)
            new = {i.filename: p.read_bytes() for i, p in zip(sos, paths, strict=True)}
        saved = sum(i.file_size - len(new[i.filename]) for i in sos)
        rows = []
        with zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as out:
            for i in infos:
                if i.filename == record:
                    continue
                data = new.get(i.filename)
                if data is None:
                    data = z.read(i)
                out.writestr(i, data, compress_type=zipfile.ZIP_DEFLATED, compresslevel=1)
                rows.append(_record_line(i.filename, data))
            rows.append(f"{record},,")
            out.writestr(record, "\n".join(rows) + "\n")
    return saved


def _stage(sc: Scenario, tmp: Path) -> Scenario:
    """Copy the scenario's folder (its files, not subfolders) where any container user reads it.

    The nodes run as uid 10001 and read the scenario through a bind mount (compose) or a
    config (stack); a private folder such as a test's temporary one would be unreadable.
    """
    dst = tmp / "scenario"
    dst.mkdir()
    for f in sc.path.resolve().parent.iterdir():
        if f.is_file() and f.stat().st_size < 64 * 2**20:
            shutil.copy2(f, dst / f.name)
            (dst / f.name).chmod(0o644)
    for d in (tmp, dst):
        d.chmod(0o755)
    return load_scenario(dst / sc.path.name)


@contextlib.contextmanager
def _no_signals() -> Iterator[None]:
    """Hold Ctrl-C and SIGTERM off while tearing down (a second Ctrl-C must not leave debris)."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@dataclass
class _Box:
    service: str
    id: str
    state: str
    status: str


def _containers(docker: str, label: str, strip: str = "") -> dict[str, _Box]:
    """This host's containers carrying ``label``, by service name (``strip`` taken off)."""
    key = "com.docker.swarm.service.name" if strip else "com.docker.compose.service"
    fmt = "{{.ID}}\t{{.Label " + f'"{key}"' + "}}\t{{.State}}\t{{.Status}}"
    r = _run([docker, "ps", "-a", "--no-trunc", "--filter", f"label={label}", "--format", fmt])
    boxes: dict[str, _Box] = {}
    for line in r.stdout.splitlines():
        parts = line.split("\t")
        if len(parts) == 4:
            svc = parts[1].removeprefix(strip)
            # A swarm service may have had several tasks: the running one wins.
            if svc not in boxes or parts[2] == "running":
                boxes[svc] = _Box(svc, parts[0], parts[2], parts[3])
    return boxes


def _shown(b: _Box | None) -> str:
    """A container's state as the progress lines show it: created, running (healthy), exited 0."""
    if b is None:
        return "not created yet"
    if b.state == "exited":
        return b.status.split(")")[0].replace("Exited (", "exited ")
    health = b.status.partition("(")[2].rstrip(")") if "(" in b.status else ""
    return f"{b.state} ({health})" if health else b.state


def _exit_code(docker: str, cid: str) -> int:
    r = _run([docker, "inspect", "-f", "{{.State.ExitCode}}", cid])
    return int(r.stdout.strip() or 1)


def _follow(
    docker: str,
    label: str,
    services: list[str],
    timeout: float,
    out: Path,
    strip: str = "",
    failover: bool = False,
) -> tuple[dict[str, _Box], list[str]]:
    """Show each container's state as it changes; return once the recorder has exited, with
    the agents lost on the way.

    A node that exits non-zero before the recorder ends the wait too (the run cannot finish),
    except, with ``failover`` (wall clock, a method that re-plans), an agent that had been up
    (healthy): the others re-plan without it and the recorder completes without it. On a
    timeout every container's log is saved in ``out/logs`` before giving up.
    """
    t_end = time.time() + timeout
    shown: dict[str, str] = {}
    healthy: set[str] = set()
    lost: list[str] = []
    while True:
        boxes = _containers(docker, label, strip)
        for s in services:
            now = _shown(boxes.get(s))
            if now == "running (healthy)":
                healthy.add(s)
            if shown.get(s) != now:
                shown[s] = now
                say(f"  {s:<10} {now}")
        rec = boxes.get("recorder")
        if rec is not None and rec.state in ("exited", "dead"):
            return boxes, lost
        for b in boxes.values():
            done = b.state in ("exited", "dead") and b.service != "recorder"
            if not done or b.service in lost or _exit_code(docker, b.id) == 0:
                continue
            if failover and b.service.startswith("agent-") and b.service in healthy:
                lost.append(b.service)
                say(f"  {b.service} was lost during the run: the others go on without it")
                continue
            return boxes, lost
        if time.time() > t_end:
            _save_logs(docker, boxes, out)
            raise RunError(f"the recorder had not finished after {timeout:g} s")
        time.sleep(0.5)


def _save_logs(docker: str, boxes: dict[str, _Box], out: Path) -> None:
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    for s, b in boxes.items():
        r = _run([docker, "logs", b.id])
        (logs / f"{s}.log").write_text(r.stdout + r.stderr)


def _collect(
    docker: str, boxes: dict[str, _Box], run: str, out: Path, lost: Sequence[str] = ()
) -> int:
    """Copy the recorder's run directory to ``out``; returns the recorder's exit code.
    ``lost``: agents the run went on without (:func:`_follow`), not failures."""
    failed = [
        b.service
        for b in boxes.values()
        if b.service != "recorder"
        and b.service not in lost
        and b.state in ("exited", "dead")
        and _exit_code(docker, b.id) != 0
    ]
    rec = boxes["recorder"]
    code = _exit_code(docker, rec.id) if rec.state in ("exited", "dead") else 1
    out.mkdir(parents=True, exist_ok=True)
    _save_logs(docker, boxes, out)
    if failed:
        say(f"failed: {', '.join(failed)} (their logs: {out / 'logs'})")
        return code or 1
    r = _run([docker, "cp", f"{rec.id}:{RUN_DIR}/{run}/.", str(out)])
    if r.returncode != 0:
        say(f"no run directory to copy ({_last_line(r.stderr)})")
        return code or 1
    if lost:
        say(f'lost during the run: {", ".join(lost)} (metrics.json: faults, action "died")')
    say(f"recorder exited {code}; outputs in {out}")
    return code


def _failover(sc: Scenario, opts: RunOptions) -> bool:
    """Whether the agents re-plan around a peer lost during the run (wall clock, a method
    that re-plans: docs/network.md, "Unscheduled deaths")."""
    if opts.clock != "wall":  # no plan to design for the answer
        return False
    return failover(sc, method_for(sc, design(sc), opts.method), Clock.wall())


def host_blas_env() -> dict[str, str]:
    """This host's OpenBLAS kernel settings (``OPENBLAS_CORETYPE``, ``OPENBLAS_L2_SIZE``, ...).

    A container's OpenBLAS picks its kernel from the CPU; a host that forces one (some
    processors need it) computes the last bits differently. ``--run`` hands the host's
    settings to every node so that a container run equals ``fdo simulate`` on this host bit
    for bit. The thread count is the image's own (one thread, as the launcher's nodes).
    """
    return {
        k: v
        for k, v in sorted(os.environ.items())
        if k.startswith("OPENBLAS_") and k != "OPENBLAS_NUM_THREADS"
    }


def _env(opts: RunOptions, run: str) -> dict[str, str]:
    return dict(
        os.environ,
        FDO_IMAGE=opts.image,
        FDO_RUN=run,
        FDO_CLOCK=opts.clock,
        FDO_METHOD=opts.method,
        **opts.env,
    )


def compose_run(sc: Scenario, out: Path, opts: RunOptions) -> int:
    """Run ``sc`` with compose on this host's engine; returns the recorder's exit code."""
    eng = find_engine(compose=True)
    assert eng.compose is not None
    ensure_image(eng, opts)
    run = opts.run or run_id_default(sc)
    project = f"{project_name(sc)}-{secrets.token_hex(3)}"
    tmp = Path(tempfile.mkdtemp(prefix="fdo-compose-"))
    boxes: dict[str, _Box] = {}
    try:
        with sigterm_interrupts():
            staged = _stage(sc, tmp)
            file = tmp / "docker-compose.yml"
            file.write_text(compose_yaml(staged, tmp, host_blas_env()))
            base = [*eng.compose, "-p", project, "-f", str(file)]
            env = _env(opts, run)
            say(f"{' '.join([Path(eng.compose[0]).name, *eng.compose[1:]])} project {project}")
            r = _run([*base, "up", "-d", "--no-build"], timeout=300, env=env)
            if r.returncode != 0:
                raise RunError(f"compose up failed: {_last_line(r.stderr)}")
            services = [
                "router",
                *(f"agent-{i}" for i in range(1, sc.system.N + 1)),
                "plant",
                "recorder",
            ]
            label = f"com.docker.compose.project={project}"
            boxes, lost = _follow(
                eng.docker, label, services, opts.timeout, out, failover=_failover(sc, opts)
            )
            return _collect(eng.docker, boxes, run, out, lost)
    except KeyboardInterrupt:
        raise Interrupted("the compose run was stopped and torn down") from None
    finally:
        with _no_signals():
            say(f"tearing down {project}")
            _run(
                [
                    *eng.compose,
                    "-p",
                    project,
                    "-f",
                    str(tmp / "docker-compose.yml"),
                    "down",
                    "-v",
                    "--remove-orphans",
                    "-t",
                    "5",
                ],
                timeout=300,
                env=_env(opts, run),
            )
            shutil.rmtree(tmp, ignore_errors=True)


def stack_run(sc: Scenario, out: Path, opts: RunOptions) -> int:
    """Deploy ``sc`` as a stack on this engine's swarm (a manager); the recorder's exit code.

    The recorder must run here to be copied from: on a one-node swarm it always does; on
    several, its placement constraint (``node.role == manager``) should name this node.
    """
    eng = find_engine(compose=False)
    fmt = "{{.Swarm.LocalNodeState}} {{.Swarm.ControlAvailable}}"
    r = _run([eng.docker, "info", "--format", fmt])
    if r.stdout.split() != ["active", "true"]:
        msg = "this engine is not a swarm manager (docker swarm init, or run on a manager)"
        raise InputError(msg, field="--stack")
    ensure_image(eng, opts)
    run = opts.run or run_id_default(sc)
    name = f"{project_name(sc)}-{secrets.token_hex(3)}"
    tmp = Path(tempfile.mkdtemp(prefix="fdo-stack-"))
    boxes: dict[str, _Box] = {}
    try:
        with sigterm_interrupts():
            staged = _stage(sc, tmp)
            d = stack_dict(staged, tmp, host_blas_env())
            d["configs"]["scenario"]["name"] = f"{name}-scenario"  # one config per run
            file = tmp / "stack.yml"
            file.write_text(_emit(d, 0))
            say(f"docker stack deploy {name}")
            r = _run(
                [eng.docker, "stack", "deploy", "--resolve-image", "never", "-c", str(file), name],
                timeout=300,
                env=_env(opts, run),
            )
            if r.returncode != 0:
                raise RunError(f"docker stack deploy failed: {_last_line(r.stderr)}")
            services = [
                "router",
                *(f"agent-{i}" for i in range(1, sc.system.N + 1)),
                "plant",
                "recorder",
            ]
            label = f"com.docker.stack.namespace={name}"
            boxes, lost = _follow(
                eng.docker, label, services, opts.timeout, out, f"{name}_", _failover(sc, opts)
            )
            return _collect(eng.docker, boxes, run, out, lost)
    except KeyboardInterrupt:
        raise Interrupted("the stack was stopped and removed") from None
    finally:
        with _no_signals():
            say(f"removing stack {name}")
            _run([eng.docker, "stack", "rm", name], timeout=120)
            _wait_gone(eng.docker, f"com.docker.stack.namespace={name}", name)
            shutil.rmtree(tmp, ignore_errors=True)


def _wait_gone(docker: str, label: str, name: str, timeout: float = 60.0) -> None:
    """``docker stack rm`` returns at once: wait until its containers and network are gone."""
    t_end = time.time() + timeout
    while time.time() < t_end:
        left = _run([docker, "ps", "-aq", "--filter", f"label={label}"]).stdout.split()
        nets = _run([docker, "network", "ls", "-q", "--filter", f"label={label}"]).stdout.split()
        if not left and not nets:
            return
        time.sleep(0.5)
    say(f"stack {name}: containers or its network still there after {timeout:g} s")
