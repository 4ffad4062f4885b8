"""The command line of a node process: what the launcher writes and every node reads.

One :class:`NodeArgs` describes ``fdo <role> ...`` whole: the launcher and ``fdo compose``
write it with :meth:`NodeArgs.to_argv`, a node forked by the zygote reads it back with
:meth:`NodeArgs.from_argv`, and the typer commands of ``fdo agent|plant|recorder|router``
(cli/nodes.py) build the same object from the same flags.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from fdo.errors import InputError
from fdo.net import security
from fdo.net.protocol import Keys
from fdo.net.transport import MODES, ZenohOptions, make_config

__all__ = ["CLOCKS", "ROLES", "NodeArgs", "check_zenoh"]

CLOCKS = ("virtual", "wall")
ROLES = ("agent", "plant", "recorder", "router")
#: Flags that take a value, and the field each sets (the Zenoh ones on ``zenoh``).
_VALUED = {
    "--plan": "plan",
    "--run": "run",
    "--clock": "clock",
    "--method": "method",
    "--id": "id",
    "--out": "out",
    "-o": "out",
    "--spec": "spec",
    "--metrics-port": "metrics_port",
}
_ZENOH = {
    "--mode": "mode",
    "--listen": "listen",
    "-l": "listen",
    "--connect": "connect",
    "-e": "connect",
    "--zenoh-config": "config_file",
    "--tls-ca": "tls_ca",
    "--tls-cert": "tls_cert",
    "--tls-key": "tls_key",
    "--acl": "acl_file",
}
_FLAGS = {"--figures": ("figures", True), "--no-figures": ("figures", False)}
_FLAGS["--expect-launcher"] = ("expect_launcher", True)


@dataclass
class NodeArgs:
    """Everything a node process is started with (its command line, parsed).

    Attributes
    ----------
    role : ``agent``, ``plant``, ``recorder`` or ``router``.
    scenario : the scenario file (a router has none).
    plan : the plan file; ``None``: design the plan from the scenario
        (:func:`fdo.config.design.load_plan_for`).
    run : the run id, the key-expression namespace.
    clock, method : the run's clock and the agents' estimator.
    id : the agent's id (agents only).
    out : the recorder's run directory.
    spec : the run's decisions, derived once (run.json beside plan.json).
    figures : the recorder writes the PNG figures.
    expect_launcher : started by ``fdo swarm up``: plant and recorder wait for the launcher.
    metrics_port : serve Prometheus metrics on this port (net/prom.py).
    zenoh : how the process joins the network.
    """

    role: str
    scenario: Path = Path()
    plan: Path | None = None
    run: str = "default"
    clock: str = "virtual"
    method: str = "kernel"
    id: int | None = None
    out: Path | None = None
    spec: Path | None = None
    figures: bool = True
    expect_launcher: bool = False
    metrics_port: int | None = None
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)

    @property
    def keys(self) -> Keys:
        """The run's key expressions."""
        return Keys(self.run)

    def with_(self, **changes: object) -> NodeArgs:
        """A copy with ``changes`` (another role, id, Zenoh options)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    def to_argv(self) -> list[str]:
        """``<role> SCENARIO --plan ... <zenoh flags>``: the command line after ``fdo``."""
        argv = [self.role]
        if self.role != "router":
            argv += [str(self.scenario)]
            if self.plan is not None:
                argv += ["--plan", str(self.plan)]
            argv += ["--run", self.run, "--clock", self.clock, "--method", self.method]
        if self.id is not None:
            argv += ["--id", str(self.id)]
        if self.out is not None:
            argv += ["--out", str(self.out)]
        if self.spec is not None:
            argv += ["--spec", str(self.spec)]
        if self.role == "recorder" and not self.figures:
            argv += ["--no-figures"]
        if self.expect_launcher:
            argv += ["--expect-launcher"]
        argv += self.zenoh.to_args()
        if self.metrics_port is not None:
            argv += ["--metrics-port", str(self.metrics_port)]
        return argv

    @classmethod
    def from_argv(cls, argv: list[str]) -> NodeArgs:
        """Parse what :meth:`to_argv` writes (and the same flags in any order), checked.

        Raises
        ------
        InputError
            An unknown role or flag, a flag without its value, or a value :meth:`check`
            refuses; the message names the flag.
        """
        if not argv or argv[0] not in ROLES:
            found = argv[0] if argv else "nothing"
            raise InputError(f"expected one of {', '.join(ROLES)}, found {found!r}", field="role")
        values: dict[str, object] = {"role": argv[0]}
        zenoh: dict[str, object] = {"listen": [], "connect": []}
        rest, positional = argv[1:], []
        n = 0
        while n < len(rest):
            a = rest[n]
            if a in _FLAGS:
                name, v = _FLAGS[a]
                values[name] = v
                n += 1
                continue
            if a in _VALUED or a in _ZENOH:
                if n + 1 >= len(rest):
                    raise InputError("expected a value", field=a)
                v_raw = rest[n + 1]
                n += 2
                if a in _ZENOH:
                    name = _ZENOH[a]
                    if name in ("listen", "connect"):
                        zenoh[name].append(v_raw)  # type: ignore[attr-defined]
                    else:
                        zenoh[name] = v_raw if name == "mode" else Path(v_raw)
                else:
                    values[_VALUED[a]] = _typed(_VALUED[a], v_raw, a)
                continue
            if a.startswith("-"):
                raise InputError(f"no such option {a!r}", field=a)
            positional.append(a)
            n += 1
        if values["role"] != "router":
            if len(positional) != 1:
                raise InputError(
                    f"expected one scenario file, found {len(positional)} arguments",
                    field="SCENARIO",
                )
            values["scenario"] = Path(positional[0])
        elif positional:
            raise InputError(f"expected no arguments, found {positional}", field="router")
        if values["role"] == "router" and "mode" not in zenoh:
            zenoh["mode"] = "router"
        args = cls(**values, zenoh=ZenohOptions(**zenoh))  # type: ignore[arg-type]
        args.check()
        return args

    def check(self) -> None:
        """Refuse what no node can run with; raises :class:`InputError` naming the flag."""
        if self.role not in ROLES:
            raise InputError(
                f"expected one of {', '.join(ROLES)}, found {self.role!r}", field="role"
            )
        if self.clock not in CLOCKS:
            raise InputError(
                f"expected one of {', '.join(CLOCKS)}, found {self.clock!r}", field="--clock"
            )
        if self.metrics_port is not None and not 1 <= self.metrics_port <= 65535:
            raise InputError(
                f"expected a TCP port, found {self.metrics_port}", field="--metrics-port"
            )
        if self.role == "agent" and self.id is None:
            raise InputError("expected the agent's id", field="--id")
        if self.role == "recorder" and self.out is None:
            raise InputError("expected the run directory", field="--out")
        check_zenoh(self.zenoh)


def _typed(name: str, raw: str, flag: str) -> object:
    if name in ("id", "metrics_port"):
        try:
            return int(raw)
        except ValueError:
            raise InputError(f"expected an integer, found {raw!r}", field=flag) from None
    if name in ("plan", "out", "spec"):
        return Path(raw)
    return raw


def check_zenoh(opts: ZenohOptions) -> None:
    """Refuse Zenoh options no session opens with: a bad mode, missing files, a partial TLS
    identity, an identity or access control that does not load."""
    if opts.mode not in MODES:
        raise InputError(f"expected one of {', '.join(MODES)}, found {opts.mode!r}", field="--mode")
    if opts.config_file is not None and not opts.config_file.is_file():
        raise InputError("no such file", field="--zenoh-config", source=str(opts.config_file))
    flags = {
        "--tls-ca": opts.tls_ca,
        "--tls-cert": opts.tls_cert,
        "--tls-key": opts.tls_key,
        "--acl": opts.acl_file,
    }
    for flag, path in flags.items():
        if path is not None and not path.is_file():
            raise InputError("no such file", field=flag, source=str(path))
    given = [f for f in ("--tls-ca", "--tls-cert", "--tls-key") if flags[f] is not None]
    if given and len(given) < 3:
        missing = sorted({"--tls-ca", "--tls-cert", "--tls-key"} - set(given))
        raise InputError(
            f"mutual TLS needs all three; missing {', '.join(missing)}", field=given[0]
        )
    if opts.tls_ca is not None and opts.tls_cert is not None and opts.tls_key is not None:
        why = security.check_identity(
            security.Identity("", opts.tls_cert, opts.tls_key, opts.tls_ca)
        )
        if why is not None:
            flag, msg = why.split(": ", 1)
            raise InputError(msg, field=flag)
    if opts.acl_file is not None:
        try:
            make_config(opts)  # builds the configuration only; nothing is opened
        except ValueError as e:
            raise InputError(str(e), field="--acl", source=str(opts.acl_file)) from None
