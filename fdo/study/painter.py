"""A run directory's figures, drawn by a process of their own beside the work that feeds them.

Drawing the PNGs of a run (:mod:`fdo.study.figures`) is a third of ``fdo simulate`` on the
paper example: importing matplotlib alone is 0.5 s, and a 32-agent states figure another
second. The engine uses one core; a :class:`Painter` is a child process (``python -m
fdo.study.painter``) that imports matplotlib on the other core while the run goes on, and
then draws each figure it is sent while its sender computes the metrics.

The child is exec'd, not forked, so a process that holds a Zenoh session (the recorder) may
start one. Jobs and replies are pickled on the child's stdin and a duplicate of its stdout
(the child's own stdout goes to stderr, so that nothing it prints can garble a reply). A
figure drawn here is the very file the sender would have drawn: the same functions, the same
arrays. If the child cannot start or dies, the figures not yet drawn are drawn in the
sender's process, with one line on stderr saying so.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import subprocess
import sys
import traceback
from collections.abc import Callable
from types import TracebackType
from typing import IO, Any

from fdo.study import figures

__all__ = ["FIGURE_JOBS", "Painter", "PainterError"]

#: What a painter can draw, by the name a job gives.
FIGURE_JOBS: dict[str, Callable[..., Any]] = {
    "states": figures.plot_states,
    "errors": figures.plot_errors,
}


class PainterError(RuntimeError):
    """A figure failed in the painter process (the message holds its traceback)."""


class Painter:
    """A child process that draws figures: :meth:`draw` sends one, :meth:`wait` waits for all.

    Use it as a context manager (the child ends with the block). Jobs run in the order sent;
    :meth:`draw` returns at once unless the pipe is full.
    """

    def __init__(self) -> None:
        self._proc: subprocess.Popen[bytes] | None = None
        self._pending: list[tuple[str, tuple[Any, ...]]] = []
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "fdo.study.painter"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                close_fds=True,
            )
        except OSError as e:
            self._fallback(f"could not start ({e})")

    @property
    def alive(self) -> bool:
        """Whether figures go to the child process (else they are drawn here)."""
        return self._proc is not None

    def draw(self, name: str, *args: Any) -> None:
        """Have the figure ``FIGURE_JOBS[name](*args)`` drawn (its first argument: the PNG)."""
        if name not in FIGURE_JOBS:
            raise ValueError(f"no figure job {name!r}: one of {sorted(FIGURE_JOBS)}")
        self._pending.append((name, args))
        proc = self._proc
        if proc is None:
            return
        assert proc.stdin is not None
        try:
            pickle.dump((name, args), proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            proc.stdin.flush()
        except OSError as e:  # BrokenPipeError: the child is gone
            self._fallback(f"ended ({e})")

    def wait(self) -> None:
        """Block until every figure sent is drawn; raise :class:`PainterError` if one failed."""
        failed: list[str] = []
        while self._pending:
            proc = self._proc
            if proc is None:  # draw the rest here
                name, args = self._pending.pop(0)
                FIGURE_JOBS[name](*args)
                continue
            assert proc.stdout is not None
            try:
                reply = pickle.load(proc.stdout)
            except (EOFError, OSError, pickle.UnpicklingError) as e:
                self._fallback(f"ended before its figures were drawn ({type(e).__name__})")
                continue
            name, args = self._pending.pop(0)
            if reply[0] != "ok":
                failed.append(f"{name}: {reply[1]}")
        if failed:
            raise PainterError("figures failed in the painter process:\n" + "\n".join(failed))

    def close(self) -> None:
        """End the child (after the figures sent are drawn, or at once if it hangs)."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        assert proc.stdin is not None and proc.stdout is not None
        with contextlib.suppress(OSError):
            proc.stdin.close()  # EOF: the child's loop ends
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        proc.stdout.close()

    def _fallback(self, why: str) -> None:
        print(f"fdo: the figure process {why}: drawing the figures here", file=sys.stderr)
        proc, self._proc = self._proc, None
        if proc is not None:
            proc.kill()
            proc.wait()
            for f in (proc.stdin, proc.stdout):
                if f is not None:
                    with contextlib.suppress(OSError):
                        f.close()

    def __enter__(self) -> Painter:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def serve(jobs: IO[bytes], replies: IO[bytes]) -> None:
    """The child's loop: draw every job read from ``jobs``, reply ``("ok",)`` or
    ``("error", traceback)`` on ``replies``, until ``jobs`` ends."""
    figures._plt(headless=True)  # matplotlib's import, while the sender still runs
    while True:
        try:
            name, args = pickle.load(jobs)
        except EOFError:
            return
        try:
            FIGURE_JOBS[name](*args)
            reply: tuple[str, ...] = ("ok",)
        except Exception:
            reply = ("error", traceback.format_exc(limit=-3).strip())
        pickle.dump(reply, replies, protocol=pickle.HIGHEST_PROTOCOL)
        replies.flush()


def _main() -> None:
    # Ctrl-C reaches the whole process group: the sender decides (its exit closes our stdin).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A real-time parent (the wall-clock recorder) must not hand its priority on.
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    replies = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # what the child prints goes to stderr, never into a reply
    sys.stdout = sys.stderr
    serve(sys.stdin.buffer, replies)
    # Every figure is written and every reply flushed: the interpreter's teardown (matplotlib's
    # modules, 0.15-0.25 s here) would only keep the sender waiting in close().
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    _main()
