"""A small TOML writer for scenario documents.

``tomllib`` reads but does not write, and the scenario format needs only a few shapes, so a
dependency is not worth it: top-level tables become sections, arrays of tables ``[[...]]``,
and leaf tables inside a section (a delay profile, a noise spec) inline tables.
``tomllib.loads(dumps(doc)) == doc`` for every scenario document.
"""

from __future__ import annotations

import math
from typing import Any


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
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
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
            out.append(f"{k} = {_value(v)}")
    for k, v in later:
        full = f"{name}.{k}" if name else k
        if isinstance(v, dict):
            out += ["", f"[{full}]"]
            _body(full, v, out)
        else:
            for item in v:
                out += ["", f"[[{full}]]"]
                _body(full, item, out)


def dumps(doc: dict[str, Any]) -> str:
    out: list[str] = []
    _body("", doc, out)
    return "\n".join(out).lstrip("\n") + "\n"
