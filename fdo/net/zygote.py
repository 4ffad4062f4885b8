"""A fork server for the swarm's nodes: import once, fork every process from it.

A node process spends most of its start-up importing numpy, scipy, Zenoh and fdo (about
1.2 s of CPU each here): at N = 32 that is 40 s of CPU before the first sample, on two
cores. ``fdo swarm up`` therefore starts one *zygote*, a fresh interpreter that imports the
node code, freezes its heap (``gc.freeze``, so children share those pages) and then forks
one child per node on request. Each child is a new session leader writing to its own log,
runs the node's entry point on its command line (net/nodes/entry.py, what ``fdo <role> ...``
runs in a fresh interpreter too), and ends with ``os._exit``.

Why forking is safe here: the zygote never opens a Zenoh session (the Zenoh rule is never
to fork a process holding one) and runs a single thread (it refuses to fork otherwise; one
BLAS thread is what the launcher's environment asks for anyway).

Protocol: one JSON object per line. The launcher writes requests on the zygote's stdin,
``{"argv": [role, ...], "log": path, "append": bool, "env": {...}}``; the zygote answers on
its stdout ``{"ready": true}`` once imported, ``{"started": pid}`` per request (in order)
and ``{"exited": pid, "code": c}`` when it reaps a child (``c`` as in
``subprocess.Popen.returncode``: negative for a signal). End of its stdin ends the zygote.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import json
import os
import select
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import IO, Any

__all__ = ["Forked", "Zygote", "serve"]

#: A directory: every forked node writes a cProfile of its run there (``agent-7.prof``).
PROFILE_ENV = "FDO_PROFILE_DIR"
#: Bytes of argument space the zygote starts with: each fork writes its command line there.
TITLE_ROOM = 16384
#: Seconds the launcher waits for the zygote's imports.
READY_TIMEOUT = 60.0


class Forked:
    """A node forked by the zygote, with the part of ``subprocess.Popen`` the launcher uses."""

    def __init__(self, zygote: Zygote, pid: int) -> None:
        self.pid = pid
        self._z = zygote

    @property
    def returncode(self) -> int | None:
        return self._z.codes.get(self.pid)

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        with self._z.cond:
            if not self._z.cond.wait_for(lambda: self.pid in self._z.codes, timeout):
                raise subprocess.TimeoutExpired(["fdo", str(self.pid)], timeout or 0.0)
        return self._z.codes[self.pid]


class Zygote:
    """The launcher's end: start the zygote, fork nodes from it, learn how they exit.

    The constructor only starts it: :meth:`wait_ready` (or the first :meth:`spawn`) waits for
    its imports and raises OSError if it cannot start or refuses to fork (the caller then
    starts fresh interpreters instead).
    """

    def __init__(self, python: str, env: dict[str, str], log: Path) -> None:
        with log.open("wb") as fh:
            self.proc = subprocess.Popen(
                [python, "-m", "fdo.net.zygote", " " * TITLE_ROOM],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=fh,
                env=env,
                start_new_session=True,
            )
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self._in: IO[bytes] = self.proc.stdin
        self.codes: dict[int, int] = {}
        self.cond = threading.Condition()
        self._started: list[int] = []
        self._ready = False
        self._closed = False
        self._reader = threading.Thread(target=self._read, args=(self.proc.stdout,), daemon=True)
        self._reader.start()
        self.log = log

    def wait_ready(self) -> None:
        """Wait for the zygote's imports (the caller plans meanwhile); raises OSError if it
        does not come up, after ending it."""
        with self.cond:
            self.cond.wait_for(lambda: self._ready or self._closed, READY_TIMEOUT)
        if not self._ready:
            self.close()
            raise OSError(f"the node zygote did not start (see {self.log})")

    def _read(self, out: IO[bytes]) -> None:
        for line in out:
            msg = json.loads(line)
            with self.cond:
                if "ready" in msg:
                    self._ready = True
                elif "started" in msg:
                    self._started.append(int(msg["started"]))
                elif "exited" in msg:
                    self.codes[int(msg["exited"])] = int(msg["code"])
                self.cond.notify_all()
        with self.cond:
            self._closed = True
            self.cond.notify_all()

    def spawn(self, argv: list[str], log: Path, append: bool, env: dict[str, str]) -> Forked:
        """Fork ``fdo argv...`` with stdout and stderr to ``log``."""
        self.wait_ready()
        req = {"argv": argv, "log": str(log), "append": append, "env": env}
        with self.cond:
            self._in.write(json.dumps(req).encode() + b"\n")
            self._in.flush()
            if not self.cond.wait_for(lambda: self._started or self._closed, READY_TIMEOUT):
                raise OSError("the node zygote did not answer")
            if not self._started:
                raise OSError("the node zygote ended")
            return Forked(self, self._started.pop(0))

    def close(self) -> None:
        """End the zygote; children still running get SIGTERM (they die with it)."""
        with contextlib.suppress(OSError):
            self._in.close()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout=5)
        if self.proc.stdout is not None:
            self.proc.stdout.close()


def _tasks() -> int:
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return threading.active_count()


def _child(req: dict[str, Any], wake: tuple[int, int]) -> None:
    """In the fork: become ``fdo argv...`` in a session of its own; never returns."""
    code = 1
    try:
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)  # the zygote ignores it
        for fd in wake:
            os.close(fd)
        os.setsid()
        flags = os.O_WRONLY | os.O_CREAT | (os.O_APPEND if req["append"] else os.O_TRUNC)
        log = os.open(req["log"], flags, 0o644)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(log, 1)
        os.dup2(log, 2)
        os.close(log)
        os.close(null)
        os.environ.clear()
        os.environ.update(req["env"])
        os.environ["FDO_PARENT_PID"] = str(os.getppid())  # die with the zygote
        sys.argv = ["fdo", *req["argv"]]
        _name(req["argv"])
        from fdo.net.nodes.entry import main

        prof = os.environ.get(PROFILE_ENV)
        try:
            if prof:  # a CPU profile of this node, for snakeviz or pstats
                import cProfile

                label = _label(req["argv"])
                box: dict[str, Any] = {"main": main, "argv": req["argv"]}
                cProfile.runctx("code = main(argv)", globals(), box, f"{prof}/{label}.prof")
                code = int(box.get("code", 1))
            else:
                code = main(req["argv"])
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    except BaseException:
        import traceback

        traceback.print_exc()
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)


def _label(argv: list[str]) -> str:
    """``agent-7`` for ``agent ... --id 7``, ``plant`` for ``plant ...``."""
    ident = [argv[argv.index("--id") + 1]] if "--id" in argv[:-1] else []
    return "-".join([*argv[:1], *ident]) or "node"


def _name(argv: list[str]) -> None:
    """Show the fork as the command it runs, to ps, top, pgrep and psutil.

    Its name becomes ``fdo-agent-7`` (``PR_SET_NAME``) and its command line ``python -m fdo
    agent ...``, written over the zygote's own argument strings, which the launcher padded
    for this (how setproctitle does it on Linux: a region whose last byte is not NUL is
    read by the kernel as one string, up to its first NUL).
    """
    name = f"fdo-{_label(argv)}"
    with contextlib.suppress(OSError, AttributeError, ValueError, IndexError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(15, name.encode()[:15], 0, 0, 0)  # PR_SET_NAME
        with open("/proc/self/stat", "rb") as fh:
            fields = fh.read().rsplit(b")", 1)[1].split()
        start, end = int(fields[45]), int(fields[46])  # fields 48 and 49: arg_start, arg_end
        title = " ".join([sys.executable, "-m", "fdo", *argv]).encode()
        if start and len(title) + 2 <= end - start:
            buf = title + b"\0" + b" " * (end - start - len(title) - 1)
            ctypes.memmove(start, buf, len(buf))


def _say(msg: dict[str, Any]) -> None:
    os.write(1, json.dumps(msg).encode() + b"\n")


def _reap() -> None:
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        _say({"exited": pid, "code": os.waitstatus_to_exitcode(status)})


def serve() -> None:
    """The zygote's main loop (``python -m fdo.net.zygote``)."""
    from fdo.net.nodes.common import die_with_parent

    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the launcher ends it by closing stdin
    import fdo.net.nodes.agent
    import fdo.net.nodes.entry
    import fdo.net.nodes.plant
    import fdo.net.nodes.recorder
    import fdo.net.nodes.router  # noqa: F401

    if _tasks() != 1:
        print(f"zygote: {_tasks()} threads after the imports: will not fork", file=sys.stderr)
        return
    gc.collect()
    gc.freeze()
    r, w = os.pipe()
    os.set_blocking(r, False)
    os.set_blocking(w, False)
    signal.set_wakeup_fd(w)
    signal.signal(signal.SIGCHLD, lambda signum, frame: None)
    _say({"ready": True})
    buf = b""
    while True:
        try:
            ready, _, _ = select.select([0, r], [], [])
        except InterruptedError:
            continue
        if r in ready:
            with contextlib.suppress(BlockingIOError):
                os.read(r, 4096)
            _reap()
        if 0 in ready:
            data = os.read(0, 65536)
            if not data:
                return
            buf += data
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                req = json.loads(line)
                pid = os.fork()
                if pid == 0:
                    _child(req, (r, w))
                _say({"started": pid})


if __name__ == "__main__":
    serve()
