"""A small TOML writer for scenario documents.

``tomllib`` reads but does not write, and the scenario format needs only a few shapes, so a
dependency is not worth it: top-level tables become sections, arrays of tables ``[[...]]``,
and leaf tables inside a section (a delay profile, a noise spec) inline tables.
``tomllib.loads(dumps(doc)) == doc`` for every scenario document, and for any document of
strings, booleans, 64-bit integers, floats, lists and tables (NaN reads back as a NaN).
"""

from __future__ import annotations

import math
import re
from typing import Any

__all__ = ["dumps"]

_BARE = re.compile(r"[A-Za-z0-9_-]+")
#: What a TOML basic string must escape: the quote, the backslash and the control characters
#: other than tab.
_ESCAPE = re.compile(r'["\\\x00-\x08\x0a-\x1f\x7f]')
_SHORT = {'"': '\\"', "\\": "\\\\", "\n": "\\n", "\r": "\\r", "\b": "\\b", "\f": "\\f"}


def _string(v: str) -> str:
    return '"' + _ESCAPE.sub(lambda m: _SHORT.get(m[0], f"\\u{ord(m[0]):04x}"), v) + '"'


def _key(k: str) -> str:
    return k if _BARE.fullmatch(k) else _string(k)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def _nested(v: dict[str, Any]) -> bool:
    return any(isinstance(x, dict) or _table_array(x) for x in v.values())


def _body(name: str, table: dict[str, Any], out: list[str]) -> None:
    later = []
    for k, v in table.items():
        if (isinstance(v, dict) and (not name or _nested(v))) or _table_array(v):
            later.append((k, v))
        else:
            out.append(f"{_key(k)} = {_value(v)}")
    for k, v in later:
        full = f"{name}.{_key(k)}" if name else _key(k)
        if isinstance(v, dict):
            out += ["", f"[{full}]"]
            _body(full, v, out)
        else:
            for item in v:
                out += ["", f"[[{full}]]"]
                _body(full, item, out)


def dumps(doc: dict[str, Any]) -> str:
    """The TOML text of ``doc``.

    Parameters
    ----------
    doc : a document as :func:`tomllib.loads` returns them (no dates or times).

    Returns
    -------
    Text that :func:`tomllib.loads` reads back as ``doc``.

    Raises
    ------
    TypeError
        For a value TOML has no form for here (a tuple, None, an object).
    """
    out: list[str] = []
    _body("", doc, out)
    return "\n".join(out).lstrip("\n") + "\n"
