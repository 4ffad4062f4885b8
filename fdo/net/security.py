"""Per-run certificates and per-process access control (``fdo swarm up --secure``).

Pure: certificate files in a directory in, Zenoh configuration *dicts* out. Nothing here
imports Zenoh; net/transport.py turns the dicts into a ``zenoh.Config``.

- **A certificate authority per run.** :func:`make_pki` issues one certificate per process,
  its common name the process's name (:func:`common_name`: ``agent-3``, ``plant``, ...),
  with the host names and addresses it listens on as subject alternative names. The CA's
  private key is never written: once a run's certificates exist, nobody can issue another.
  Private keys are written with mode 0600.
- **Mutual TLS on every link** (:func:`tls_config`): every endpoint is ``tls/...``, the
  listener demands a client certificate signed by the run's CA, and ``tls`` is the only
  link protocol a process will open or accept.
- **Access control keyed by certificate name** (:func:`access_control`): every process
  holds the same rules and enforces them on what its peers send it (ingress) and on what
  it delivers to them (egress). Default deny; a subject's rules name exactly the keys its
  role publishes, subscribes to and declares liveliness on (docs/security.md).
- **Deployments that do not share a file system** (compose): :func:`service_configs` writes
  each service's certificate files and returns its complete Zenoh config, ready to be written
  as JSON and passed with ``--zenoh-config``.
"""

from __future__ import annotations

import datetime as _dt
import ipaddress
import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from fdo.net.protocol import Keys
from fdo.topology.routes import out_neighbours

#: Certificates are valid from an hour before they are made (clock skew between hosts) ...
NOT_BEFORE = _dt.timedelta(hours=1)
#: ... for a week: a run's lifetime, not a deployment's.
VALIDITY = _dt.timedelta(days=7)
#: Names every certificate carries: processes on one host reach each other on loopback.
LOOPBACK = ("localhost", "127.0.0.1")
#: File names in the run's security directory.
CA_FILE = "ca.pem"


def common_name(role: str, ident: int = 0) -> str:
    """The certificate common name of a process: ``agent-<i>``, or the role for the others."""
    return f"agent-{ident}" if role == "agent" else role


@dataclass(frozen=True)
class Identity:
    """One process's certificate and private key (PEM files) and the CA that signed it."""

    name: str
    cert: Path
    key: Path
    ca: Path


def _name(cn: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "fdo run"),
            x509.NameAttribute(NameOID.COMMON_NAME, cn),
        ]
    )


def _san(hosts: Iterable[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for h in dict.fromkeys(hosts):  # ordered, no duplicates
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(names)


def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to a file only its owner can read: created 0600, never wider."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.chmod(path, 0o600)  # an existing file keeps its mode through O_CREAT


def make_pki(
    directory: Path,
    names: Sequence[str],
    hosts: Mapping[str, Sequence[str]] | None = None,
    run: str = "",
) -> dict[str, Identity]:
    """Create a certificate authority and one certificate per name in ``directory``.

    Parameters
    ----------
    directory
        Created if missing (mode 0700). Receives ``ca.pem`` and ``<name>.pem`` /
        ``<name>.key`` per name; keys are mode 0600. The CA key stays in memory only.
    names
        The common names (:func:`common_name`), one per process.
    hosts
        Extra subject alternative names per common name: the addresses or host names that
        others use to reach it (every certificate also carries ``localhost`` and
        ``127.0.0.1``). A connecting TLS client checks the listener's certificate against
        the host in the endpoint, so a listener must carry the name it is reached by.
    run
        The run id, written into the CA's name (which run a certificate belongs to).

    Returns
    -------
    dict
        ``{name: Identity}``.
    """
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    now = _dt.datetime.now(_dt.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = _name(f"fdo run {run} CA".replace("  ", " "))
    ca_cert = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - NOT_BEFORE)
        .not_valid_after(now + VALIDITY)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), False)
        .sign(ca_key, hashes.SHA256())
    )
    ca_path = directory / CA_FILE
    ca_path.write_bytes(ca_cert.public_bytes(serialization.Encoding.PEM))
    out: dict[str, Identity] = {}
    for cn in names:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(_name(cn))
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - NOT_BEFORE)
            .not_valid_after(now + VALIDITY)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(_san([*LOOPBACK, *(hosts or {}).get(cn, ())]), critical=False)
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
            )
            .sign(ca_key, hashes.SHA256())
        )
        cert_path, key_path = directory / f"{cn}.pem", directory / f"{cn}.key"
        cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        _write_private(
            key_path,
            key.private_bytes(
                serialization.Encoding.PEM,
                serialization.PrivateFormat.PKCS8,
                serialization.NoEncryption(),
            ),
        )
        out[cn] = Identity(cn, cert_path, key_path, ca_path)
    return out


def tls_config(ident: Identity) -> dict[str, Any]:
    """Zenoh config entries (``path: value``) for mutual TLS with ``ident``'s certificate.

    The same certificate serves both directions: a process presents it when it accepts a
    link (the connecting side checks it against the endpoint's host) and when it opens one
    (the listener checks it was signed by the run's CA, and the access control reads its
    common name). Only ``tls`` links are opened or accepted.
    """
    base = "transport/link/tls"
    return {
        f"{base}/root_ca_certificate": str(ident.ca),
        f"{base}/enable_mtls": True,
        f"{base}/listen_private_key": str(ident.key),
        f"{base}/listen_certificate": str(ident.cert),
        f"{base}/connect_private_key": str(ident.key),
        f"{base}/connect_certificate": str(ident.cert),
        f"{base}/verify_name_on_connect": True,
        # A certificate that expires closes the link rather than keeping it open.
        f"{base}/close_link_on_expiration": True,
        "transport/link/protocols": ["tls"],
        # A peer listens on tcp/[::]:0 unless told otherwise: nowhere, unless told where.
        "listen/endpoints": [],
    }


def check_identity(ident: Identity) -> str | None:
    """Why ``ident``'s files cannot serve for mutual TLS (which file, what is wrong), or None."""
    try:
        ca = x509.load_pem_x509_certificate(ident.ca.read_bytes())
    except (OSError, ValueError) as e:
        return f"--tls-ca: not a PEM certificate ({e})"
    try:
        cert = x509.load_pem_x509_certificate(ident.cert.read_bytes())
    except (OSError, ValueError) as e:
        return f"--tls-cert: not a PEM certificate ({e})"
    try:
        key = serialization.load_pem_private_key(ident.key.read_bytes(), password=None)
    except (OSError, ValueError, TypeError) as e:
        return f"--tls-key: not an unencrypted PEM private key ({e})"
    if cert.issuer != ca.subject:
        return "--tls-cert: not issued by the --tls-ca certificate"
    pub = serialization.PublicFormat.SubjectPublicKeyInfo
    enc = serialization.Encoding.DER
    if key.public_key().public_bytes(enc, pub) != cert.public_key().public_bytes(enc, pub):
        return "--tls-key: not the key of the --tls-cert certificate"
    return None


@dataclass(frozen=True)
class Rights:
    """What one process may do: publish on, subscribe to, declare liveliness tokens on."""

    publish: tuple[str, ...]
    subscribe: tuple[str, ...]  # as declared (wildcards included)
    receive: tuple[str, ...]  # the concrete keys it may be sent (egress puts to it)
    tokens: tuple[str, ...]
    watch: tuple[str, ...] = ()  # liveliness subscriptions and queries


def rights(keys: Keys, adjacency: Any) -> dict[str, Rights]:
    """Every process's rights in a run of the graph ``adjacency`` (by common name).

    - agent ``i``: publishes its out-edge link keys ``link/i/j`` and its own ``est/i``,
      ``progress/i``, ``stats/agent/i`` and its membership view ``view/i``; subscribes to
      ``y/i``, ``link/*/i``, ``ctl``, its acknowledgements ``ack/agent/i`` and the others'
      views (is sent ``link/j/i`` for its in-neighbours ``j`` only); declares
      ``alive/agent/i``; watches the recorder's and the agents' tokens (a restarted
      recorder, a failed agent);
    - plant: publishes every ``y/*``, ``truth``, ``ctl``, ``stats/plant/0``; subscribes to
      ``progress/*``, ``ctl`` and ``ack/plant/0``; watches ``alive/**``;
    - recorder: the only reader of ``truth``; also ``est/*``, ``stats/*/*``,
      ``progress/*``, ``ctl``; publishes ``status``, ``ctl`` and the acknowledgements
      ``ack/*/*`` of what it has journaled;
    - launcher: publishes ``ctl``, subscribes to ``status``, watches ``alive/**``;
    - router (``--router``, ``--netns``): forwards everyone's traffic, so it may send and
      receive every key of the run. Only the router process holds its certificate.
    """
    N = adjacency.shape[0]
    k = keys
    alive_all = k.base + "/alive/**"
    out: dict[str, Rights] = {}
    for i in range(1, N + 1):
        ins = [j for j in range(1, N + 1) if adjacency[j - 1, i - 1]]
        out[common_name("agent", i)] = Rights(
            publish=(
                *(k.link(i, j) for j in out_neighbours(adjacency, i)),
                k.est(i),
                k.progress(i),
                k.stats("agent", i),
                k.view(i),
            ),
            subscribe=(k.y(i), k.link("*", i), k.ctl, k.ack("agent", i), k.view("*")),
            receive=(
                k.y(i),
                *(k.link(j, i) for j in ins),
                k.ctl,
                k.ack("agent", i),
                *(k.view(j) for j in range(1, N + 1) if j != i),
            ),
            tokens=(k.alive("agent", i),),
            watch=(k.alive("recorder", "*"), k.alive("agent", "*")),
        )
    out["plant"] = Rights(
        publish=(k.base + "/y/*", k.truth, k.ctl, k.stats("plant", 0)),
        subscribe=(k.progress("*"), k.ctl, k.ack("plant", 0)),
        receive=(k.progress("*"), k.ctl, k.ack("plant", 0)),
        tokens=(k.alive("plant", 0),),
        watch=(alive_all,),
    )
    rec_sub = (k.truth, k.est("*"), k.stats("*", "*"), k.progress("*"), k.ctl)
    out["recorder"] = Rights(
        publish=(k.status, k.ctl, k.ack("*", "*")),
        subscribe=rec_sub,
        receive=rec_sub,
        tokens=(k.alive("recorder", 0),),
        watch=(k.alive("launcher", "*"),),
    )
    out["launcher"] = Rights(
        publish=(k.ctl,),
        subscribe=(k.status,),
        receive=(k.status,),
        tokens=(k.alive("launcher", 0),),
        watch=(alive_all,),
    )
    every = (k.base + "/**",)
    out["router"] = Rights(every, every, every, every, every)
    return out


#: What every process may declare to every other (egress): interest and presence, no data.
DECLARATIONS = [
    "declare_subscriber",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]


def access_control(keys: Keys, adjacency: Any) -> dict[str, Any]:
    """The ``access_control`` section every process of the run holds (a JSON-able dict).

    Default deny. Per subject (a certificate common name, over ``tls`` links only):

    - ingress: ``put`` on its publish keys, ``declare_subscriber`` on its subscribe keys,
      ``liveliness_token`` on its own token, liveliness subscriptions/queries on its watch
      keys;
    - egress: ``put`` of its receive keys only, so a key reaches no process outside its
      readers even if the process asks for it; declarations (subscribers, tokens) go to
      everyone, because a publisher must learn who listens, and the receiving side's
      ingress rules decide what it may do with that.

    Zenoh allows a declaration only if one rule's key expression *includes* the declared
    one, so rules carry the exact wildcards the nodes declare (``link/*/3``, not ``**``).
    """
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []

    def rule(rid: str, flow: str, messages: list[str], key_exprs: Sequence[str]) -> str:
        rules.append(
            {
                "id": rid,
                "permission": "allow",
                "flows": [flow],
                "messages": messages,
                "key_exprs": list(key_exprs),
            }
        )
        return rid

    declared = keys.base + "/**"
    for cn, r in rights(keys, adjacency).items():
        ids = [
            rule(f"{cn}-put", "ingress", ["put"], r.publish),
            rule(f"{cn}-sub", "ingress", ["declare_subscriber"], r.subscribe),
            rule(f"{cn}-token", "ingress", ["liveliness_token"], r.tokens),
            rule(f"{cn}-recv", "egress", ["put"], r.receive),
            rule(f"{cn}-decl", "egress", DECLARATIONS, (declared,)),
        ]
        if r.watch:
            ids.append(
                rule(
                    f"{cn}-watch",
                    "ingress",
                    ["declare_liveliness_subscriber", "liveliness_query"],
                    r.watch,
                )
            )
        subjects.append({"id": cn, "cert_common_names": [cn], "link_protocols": ["tls"]})
        policies.append({"id": cn, "rules": ids, "subjects": [cn]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def write_acl(path: Path, acl: Mapping[str, Any]) -> Path:
    """Write an ``access_control`` section as JSON (what ``--acl`` reads)."""
    path.write_text(json.dumps(acl, indent=1) + "\n")
    return path


def service_configs(
    directory: Path,
    keys: Keys,
    adjacency: Any,
    services: Mapping[str, Sequence[str]],
    cert_dir: str | None = None,
) -> dict[str, dict[str, Any]]:
    """Certificates and a complete Zenoh config per service (for ``fdo compose --secure``).

    Parameters
    ----------
    directory
        Where the certificates are written (one CA, ``<cn>.pem``/``<cn>.key`` per service).
    keys, adjacency
        The run's key layout and graph (for the access-control rules).
    services
        ``{common name: host names it is reached by}``, e.g.
        ``{"router": ["router"], "agent-1": [], "plant": [], ...}`` (:func:`common_name`).
    cert_dir
        Where ``directory`` is mounted inside the containers (default: ``directory``
        itself); the config's file paths are written relative to it.

    Returns
    -------
    dict
        ``{common name: Zenoh config}``: a nested mapping (the TLS entries and the
        ``access_control`` section) to write as JSON and pass with ``--zenoh-config``.
        Endpoints and mode stay on the command line (``--listen tls/...``), which
        applies on top of the file.
    """
    ids = make_pki(directory, list(services), services, run=keys.run)
    acl = access_control(keys, adjacency)
    out: dict[str, dict[str, Any]] = {}
    for cn, ident in ids.items():
        if cert_dir is not None:
            base = Path(cert_dir)
            ident = Identity(cn, base / ident.cert.name, base / ident.key.name, base / CA_FILE)
        out[cn] = nested({**tls_config(ident), "access_control": acl})
    return out


def nested(entries: Mapping[str, Any]) -> dict[str, Any]:
    """``{"a/b/c": v}`` -> ``{"a": {"b": {"c": v}}}``: config paths as a config file's tree."""
    root: dict[str, Any] = {}
    for path, value in entries.items():
        *parents, leaf = path.split("/")
        node = root
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return root
