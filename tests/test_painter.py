"""The figure process: the same PNGs as drawn in process, drawn elsewhere, and a fallback."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from fdo.config.scenario import Scenario
from fdo.engine.inprocess import run_scenario
from fdo.engine.record import RunRecord
from fdo.study.outputs import FIGURES, write_run
from fdo.study.painter import Painter, PainterError
from tests.helpers import short_file


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Scenario, RunRecord]:
    sc = short_file(tmp_path_factory.mktemp("sc"), "paper", 1.5)
    return sc, run_scenario(sc, "kernel")


def _pngs(d: Path) -> dict[str, bytes]:
    return {name: (d / name).read_bytes() for name in FIGURES}


def test_a_painter_draws_the_very_files_drawn_in_process(
    tmp_path: Path, paper_run: tuple[Scenario, RunRecord]
) -> None:
    sc, run = paper_run
    here = write_run(tmp_path / "here", sc, run, figures=True)
    with Painter() as p:
        assert p.alive
        there = write_run(tmp_path / "there", sc, run, figures=True, painter=p)
        assert p.alive  # nothing fell back
    assert _pngs(tmp_path / "there") == _pngs(tmp_path / "here")
    assert there.to_dict() == here.to_dict()


def test_the_figures_are_drawn_in_another_process(tmp_path: Path) -> None:
    # A fresh interpreter: with a painter, matplotlib is never imported by the sender.
    code = textwrap.dedent(
        f"""
        import sys
        from pathlib import Path
        from fdo.engine.inprocess import run_scenario
        from fdo.study.outputs import write_run
        from fdo.study.painter import Painter
        from tests.helpers import short_file
        sc = short_file(Path({str(tmp_path)!r}), "paper", 1.5)
        with Painter() as p:
            write_run(Path({str(tmp_path / "out")!r}), sc, run_scenario(sc), painter=p)
        print(any(m.split(".")[0] == "matplotlib" for m in sys.modules))
        """
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"
    assert all((tmp_path / "out" / name).stat().st_size > 10_000 for name in FIGURES)


def test_a_dead_painter_leaves_the_figures_to_its_sender(
    tmp_path: Path, paper_run: tuple[Scenario, RunRecord], capfd: pytest.CaptureFixture[str]
) -> None:
    sc, run = paper_run
    write_run(tmp_path / "here", sc, run, figures=True)
    with Painter() as p:
        assert p._proc is not None
        p._proc.kill()
        p._proc.wait()
        write_run(tmp_path / "there", sc, run, figures=True, painter=p)
        assert not p.alive
    assert _pngs(tmp_path / "there") == _pngs(tmp_path / "here")
    err = capfd.readouterr().err
    assert err.count("the figure process ended") == 1 and "drawing the figures here" in err


def test_a_figure_that_fails_in_the_painter_is_an_error_with_its_traceback(
    tmp_path: Path, paper_run: tuple[Scenario, RunRecord]
) -> None:
    _, run = paper_run
    with Painter() as p:
        p.draw("states", tmp_path / "no" / "such" / "dir.png", run.t, run.x, run.xhat, 1.0, "t")
        with pytest.raises(PainterError, match=r"(?s)states: .*FileNotFoundError"):
            p.wait()
        assert p.alive  # one failed figure does not end the process
        p.draw("states", tmp_path / "ok.png", run.t, run.x, run.xhat, 1.0, "t")
        p.wait()
    assert (tmp_path / "ok.png").stat().st_size > 10_000
    with Painter() as p, pytest.raises(ValueError, match="no figure job 'nope'"):
        p.draw("nope")
