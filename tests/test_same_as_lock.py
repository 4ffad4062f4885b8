"""tools/same_as_lock.py: whether the newest allowed releases are the locked ones."""

from __future__ import annotations

from importlib import metadata

from tools.same_as_lock import _norm, differences, locked, main


def _installed() -> dict[str, str]:
    return {
        _norm(d.metadata["Name"]): d.version
        for d in metadata.distributions()
        if _norm(d.metadata["Name"]) != "fdo"
    }


def test_the_lock_is_read_with_its_markers_evaluated_here() -> None:
    text = "\n".join(
        [
            "# a comment",
            "numpy==2.4.6 ; python_full_version < '3.99'",
            "numpy==9.9.9 ; python_full_version >= '3.99'",
            "colorama==0.4.6 ; sys_platform == 'win32'",
            "Typing_Extensions==4.15.0",
            "    # via typer",
        ]
    )
    assert locked(text) == {"numpy": "2.4.6", "typing-extensions": "4.15.0"}


def test_this_environment_against_pins_of_itself_and_of_others() -> None:
    pins = _installed()
    assert differences(pins) == []
    other = dict(pins, numpy="0.0.1")
    assert differences(other) == [f"numpy: locked 0.0.1, installed {pins['numpy']}"]
    del other["numpy"]
    assert differences(other) == [f"numpy: not in the lock, installed {pins['numpy']}"]


def test_the_exit_code_says_whether_anything_differs(tmp_path, capsys) -> None:
    same = tmp_path / "same.lock"
    same.write_text("\n".join(f"{n}=={v}" for n, v in _installed().items()) + "\n")
    assert main([str(same)]) == 0
    off = tmp_path / "off.lock"
    off.write_text(same.read_text().replace(f"numpy=={_installed()['numpy']}", "numpy==0.0.1"))
    assert main([str(off)]) == 1
    assert "numpy: locked 0.0.1" in capsys.readouterr().out
    assert main([]) == 2
