"""Security settings of a bofarm process, turned into Zenoh 1.x configuration entries.

One pydantic model, :class:`SecurityConfig`, says what a process needs to run across machines
safely:

- **TLS** (:class:`TlsSettings`): the CA certificate that signs every farm certificate, the
  process's own certificate and key, mutual TLS on/off (the router then refuses any client
  without a certificate signed by the CA), and server-name verification on connect.
- **user/password** (:class:`PasswordAuth`): a ``user:password`` dictionary file on the router,
  a user and a password (or password file) on clients. User/password *authenticates but does
  not encrypt*; it is refused over plain TCP unless ``allow_plaintext_auth`` is set.
- **access control** (:class:`AccessControlSettings`): which identities (certificate common
  names or user names) may do what on which keys; :func:`farm_acl_policy` builds the policy of
  issue 8 from the farm's key layout (workers answer only on their own job keys, announce
  liveliness and fetch assets; operators submit/cancel/query the control keys; the coordinator
  identity may do everything).

:meth:`SecurityConfig.to_json5` returns *key path -> JSON value* entries, the same shape as
``shared.transport.TransportConfig.to_json5``, so the transport merges them with one
``out.update(...)``; every entry is checked against zenoh-python 1.10 by the tests in
``tests/security``. Insecure or inconsistent combinations raise :class:`shared.errors.ConfigError`
with what to change.

Identity names (certificate CN / user name) follow one convention, see :func:`identity`:
``coordinator`` (or ``coordinator.NAME``), ``worker.ID``, ``operator.NAME``.

Zenoh drops denied traffic silently (a denied ``get`` simply has no reply);
:func:`explain_no_reply` turns that into the message the CLI shows, and
:func:`probe_coordinator` tells "not running" from "running but denied" when it can.

``zenoh`` is imported lazily, only inside the functions that open or use a session.
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import stat
import subprocess
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr, ValidationError, field_validator

from shared import keys
from shared.errors import ConfigError, NoReplyError

if TYPE_CHECKING:  # pragma: no cover
    import zenoh

log = logging.getLogger(__name__)

#: A worker id / operator name: a ``shared.keys.check_id`` key chunk that also fits a certificate
#: CN (at most 64 characters, "operator." included).
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,54}$")

#: Liveliness token the coordinator declares while it serves; every farm identity may see it, so
#: the CLI can tell "coordinator down" from "request denied" (see :func:`probe_coordinator`).
#: Proposed for ``shared.keys`` (owned by the dispatch area) as ``COORDINATOR_LIVELINESS``.
COORDINATOR_LIVELINESS = getattr(keys, "COORDINATOR_LIVELINESS", f"{keys.PREFIX}/liveliness/coordinator")

Role = Literal["coordinator", "worker", "operator"]
IdentifyBy = Literal["cert_common_name", "username"]


def _check_name(kind: str, name: str) -> str:
    if not _NAME.match(name):
        raise ConfigError(
            f"{kind} name {name!r} is not allowed: use 1-55 letters, digits, '.', '-' or '_', "
            "starting with a letter or digit (it becomes a key-expression chunk and a certificate CN)"
        )
    return name


def identity(role: Role, name: str | None = None) -> str:
    """The identity string of a farm member: its certificate CN and its user name.

    ``identity("worker", "w1") == "worker.w1"``, ``identity("operator", "alice") ==
    "operator.alice"``, ``identity("coordinator") == "coordinator"``.
    """
    if role == "coordinator":
        return "coordinator" if name is None else f"coordinator.{_check_name('coordinator', name)}"
    if name is None:
        raise ConfigError(f"a {role} identity needs a name (e.g. {role}.w1)")
    return f"{role}.{_check_name(role, name)}"


# --------------------------------------------------------------------------------------------
# key layout (FARM_INTERFACE.md); shared.keys builds the concrete keys, these are the patterns
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class KeyLayout:
    """Key-expression patterns that access control grants, built from :mod:`shared.keys`.

    ``{w}`` is replaced by a worker id. Each pattern must *include* every concrete key the farm
    uses for that purpose (Zenoh ACL matches a message only when its key is included in a rule's
    key expression; a wider key such as ``bofarm/v1/worker/**`` never matches a narrower rule, so
    it is denied). ``tests/security/test_security_config.py`` checks the inclusion against the
    functions of :mod:`shared.keys`.
    """

    prefix: str = keys.PREFIX
    worker_jobs: str = f"{keys.PREFIX}/worker/{{w}}/**"              # keys.worker_slot_jobs / slot_job
    worker_liveliness: str = f"{keys.PREFIX}/liveliness/worker/{{w}}/**"  # keys.worker_liveliness(w, n)
    coordinator_liveliness: str = COORDINATOR_LIVELINESS
    assets: str = keys.ASSETS                                          # keys.asset(sha256)
    control: tuple[str, ...] = tuple(keys.control(n) for n in keys.CONTROL_NAMES)
    everything: str = f"{keys.PREFIX}/**"

    def for_worker(self, pattern: str, worker_id: str) -> str:
        return pattern.replace("{w}", _check_name("worker", worker_id))


DEFAULT_KEYS = KeyLayout()

# message kinds of the Zenoh 1.x access_control schema (verified against zenoh-python 1.10.2)
ACL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "declare_queryable",
    "query",
    "reply",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
)


# --------------------------------------------------------------------------------------------
# settings
# --------------------------------------------------------------------------------------------
class _Model(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class TlsSettings(_Model):
    """TLS of one process. Paths are PEM files (``farm certs create`` writes them)."""

    root_ca: Path = Field(description="CA certificate that signed every farm certificate")
    cert: Path | None = Field(None, description="this process's certificate (router: required)")
    key: Path | None = Field(None, description="private key of `cert` (PKCS#8 PEM, not world-readable)")
    mtls: bool = Field(False, description="mutual TLS: the router demands a CA-signed client certificate")
    verify_server_name: bool = Field(
        True, description="client: the router's certificate must name the host it connects to (SAN)"
    )


class PasswordAuth(_Model):
    """Zenoh user/password authentication. Router: ``dictionary_file``; client: ``user`` + password."""

    user: str | None = None
    password: SecretStr | None = Field(None, description="prefer password_file: not in argv/env/logs")
    password_file: Path | None = Field(None, description="file whose first line is the password")
    dictionary_file: Path | None = Field(None, description="router: file of 'user:password' lines")


class AccessControlSettings(_Model):
    """Who may do what (enforced by the router, i.e. the coordinator). See :func:`farm_acl_policy`."""

    identify_by: IdentifyBy = Field(
        "cert_common_name", description="match identities by mTLS certificate CN or by user name"
    )
    workers: tuple[str, ...] = Field((), description="worker ids allowed to serve jobs")
    operators: tuple[str, ...] = Field((), description="operator names allowed to use the control keys")
    coordinators: tuple[str, ...] = Field(
        ("coordinator",), description="identities with full access (a coordinator behind a separate router)"
    )

    @field_validator("workers", "operators")
    @classmethod
    def _names(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for n in v:
            if not _NAME.match(n):
                raise ValueError(f"{n!r} is not a valid worker/operator name (1-55 letters, digits, '.', '-', '_')")
        if len(set(v)) != len(v):
            raise ValueError(f"duplicate names in {list(v)}")
        return v


class SecurityConfig(_Model):
    """Security of one process; ``SecurityConfig()`` (all off) is a plain LAN setup."""

    tls: TlsSettings | None = None
    auth: PasswordAuth | None = None
    access_control: AccessControlSettings | None = None
    allow_plaintext_auth: bool = Field(
        False, description="allow user/password over plain TCP (credentials and data travel unencrypted)"
    )
    tls_only: bool = Field(True, description="with TLS: accept and open TLS links only (no plain TCP)")
    check_permissions: bool = Field(True, description="refuse world-readable private keys/password files")

    @classmethod
    def from_file(cls, path: Path) -> SecurityConfig:
        """Load a YAML or JSON file (the ``security:`` section of a process config, or all of it)."""
        import yaml

        try:
            raw = yaml.safe_load(Path(path).read_text())
        except FileNotFoundError:
            raise ConfigError(f"security config {path} does not exist") from None
        except yaml.YAMLError as e:
            raise ConfigError(f"security config {path} is not valid YAML/JSON: {e}") from e
        if isinstance(raw, dict) and "security" in raw:
            raw = raw["security"]
        return cls.parse(raw or {}, source=str(path))

    @classmethod
    def parse(cls, raw: Any, source: str = "security config") -> SecurityConfig:
        """Validate a dict; errors become a :class:`ConfigError` naming each bad field."""
        try:
            return cls.model_validate(raw)
        except ValidationError as e:
            lines = [f"  {'.'.join(str(p) for p in err['loc'])}: {err['msg']}" for err in e.errors()]
            raise ConfigError(f"{source} is invalid:\n" + "\n".join(lines)) from None

    # ------------------------------------------------------------------------------------
    def to_json5(
        self, mode: Any, listen: Sequence[str] = (), connect: Sequence[str] = ()
    ) -> dict[str, Any]:
        """Zenoh config entries (key path -> JSON value) for a process in ``mode``.

        ``mode`` is ``"router"``/``"client"``/``"peer"`` or ``shared.transport.Mode``; ``listen``
        and ``connect`` are that process's endpoints (checked: TLS settings need ``tls/``
        endpoints and plain settings refuse them). Raises :class:`ConfigError` on an insecure or
        inconsistent combination. Secrets (the password) are included in clear: never log the
        result (use :meth:`describe`).
        """
        mode = str(getattr(mode, "value", mode))
        if mode not in ("router", "client", "peer"):
            raise ConfigError(f"unknown Zenoh mode {mode!r}: use router, client or peer")
        listens = mode != "client" and bool(listen)
        out: dict[str, Any] = {}
        self._check_endpoints(listen, connect)
        if self.tls is not None:
            out.update(self._tls_entries(self.tls, mode, listens, bool(connect)))
        if self.auth is not None:
            out.update(self._auth_entries(self.auth, mode, listens, bool(connect)))
        if self.access_control is not None:
            if mode == "client":
                raise ConfigError(
                    "access control is enforced by the router (the coordinator); a client ignores "
                    "it. Remove `access_control` from this worker/CLI configuration."
                )
            self._check_acl_identities(self.access_control, listens)
            out["access_control"] = farm_acl_policy(self.access_control)
        return out

    def describe(self) -> str:
        """One line for logs (no secrets)."""
        parts = []
        if self.tls:
            parts.append("mTLS" if self.tls.mtls else "TLS")
        if self.auth:
            parts.append("user/password")
        if self.access_control:
            parts.append(f"access control by {self.access_control.identify_by}")
        return ", ".join(parts) or "no transport security (plain LAN)"

    # ------------------------------------------------------------------------------------
    def _check_endpoints(self, listen: Sequence[str], connect: Sequence[str]) -> None:
        eps = list(listen) + list(connect)
        if self.tls is not None and self.tls_only:
            plain = [e for e in eps if not e.startswith(("tls/", "quic/"))]
            if plain:
                raise ConfigError(
                    f"TLS is configured but endpoint(s) {plain} are not TLS: write them as "
                    "tls/HOST:PORT (or set tls_only: false to also allow plain links, not advised)"
                )
        if self.tls is None:
            tls_eps = [e for e in eps if e.startswith(("tls/", "quic/"))]
            if tls_eps:
                raise ConfigError(
                    f"endpoint(s) {tls_eps} use TLS but no `tls` settings are given: add "
                    "tls.root_ca (and tls.cert/tls.key on the coordinator); see docs/security.md"
                )
        if self.auth is not None and self.tls is None and not self.allow_plaintext_auth:
            raise ConfigError(
                "user/password authentication without TLS sends the password and every message "
                "unencrypted: add `tls` settings (and tls/ endpoints), or set "
                "allow_plaintext_auth: true if this network is trusted"
            )

    def _file(self, what: str, path: Path, secret: bool = False) -> str:
        p = Path(path)
        if not p.is_file():
            hint = "create it with `farm certs create`" if "TLS" in what else "create it (see docs/security.md)"
            raise ConfigError(f"{what} {p} does not exist (or is not a file): {hint}")
        if secret and self.check_permissions and p.stat().st_mode & stat.S_IROTH:
            raise ConfigError(
                f"{what} {p} is readable by every user: run `chmod o-rwx {p}` "
                "(or set check_permissions: false)"
            )
        return str(p.resolve())

    def _tls_entries(self, t: TlsSettings, mode: str, listens: bool, connects: bool) -> dict[str, Any]:
        out: dict[str, Any] = {
            "transport/link/tls/root_ca_certificate": self._file("TLS CA certificate", t.root_ca),
            "transport/link/tls/enable_mtls": t.mtls,
        }
        if (t.cert is None) != (t.key is None):
            raise ConfigError("tls.cert and tls.key go together: give both or neither")
        if listens:
            if t.cert is None:
                raise ConfigError(
                    f"a {mode} that listens on TLS needs its own certificate: set tls.cert and tls.key"
                )
            out["transport/link/tls/listen_certificate"] = self._file("TLS certificate", t.cert)
            out["transport/link/tls/listen_private_key"] = self._file("TLS private key", t.key, secret=True)  # type: ignore[arg-type]
        if connects:
            if t.mtls and t.cert is None:
                raise ConfigError(
                    "mutual TLS is on, so this process must present a certificate: set tls.cert and "
                    "tls.key (one per worker/operator, from `farm certs create`)"
                )
            if t.mtls:
                out["transport/link/tls/connect_certificate"] = self._file("TLS certificate", t.cert)  # type: ignore[arg-type]
                out["transport/link/tls/connect_private_key"] = self._file("TLS private key", t.key, secret=True)  # type: ignore[arg-type]
            out["transport/link/tls/verify_name_on_connect"] = t.verify_server_name
            if not t.verify_server_name:
                log.warning(
                    "TLS server-name verification is off: any certificate signed by the farm CA "
                    "is accepted as the coordinator"
                )
        if self.tls_only:
            out["transport/link/protocols"] = ["tls", "quic"]
        return out

    def _auth_entries(self, a: PasswordAuth, mode: str, listens: bool, connects: bool) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if listens:
            if a.dictionary_file is None:
                raise ConfigError(
                    f"a {mode} with user/password authentication needs auth.dictionary_file "
                    "(lines of 'user:password'); without it any client is admitted"
                )
            out["transport/auth/usrpwd/dictionary_file"] = self._file(
                "user/password dictionary", a.dictionary_file, secret=True
            )
        if connects or not listens:
            if not a.user:
                raise ConfigError("user/password authentication on a client needs auth.user")
            if (a.password is None) == (a.password_file is None):
                raise ConfigError("give exactly one of auth.password and auth.password_file")
            if a.password_file is not None:
                path = self._file("password file", a.password_file, secret=True)
                lines = Path(path).read_text().splitlines()
                password = lines[0] if lines else ""
            else:
                password = a.password.get_secret_value()  # type: ignore[union-attr]
            if not password:
                raise ConfigError("the password is empty")
            if ":" in a.user:
                raise ConfigError("a user name cannot contain ':' (the dictionary file separator)")
            out["transport/auth/usrpwd/user"] = a.user
            out["transport/auth/usrpwd/password"] = password
        return out

    def _check_acl_identities(self, acl: AccessControlSettings, listens: bool) -> None:
        if not listens:
            raise ConfigError(
                "access control only makes sense on the process clients connect to (the "
                "coordinator's router, which listens): this one has no listen endpoint"
            )
        if acl.identify_by == "cert_common_name" and not (self.tls and self.tls.mtls):
            raise ConfigError(
                "access control by certificate common name needs mutual TLS (tls.mtls: true): "
                "without it clients present no certificate and every request would be denied"
            )
        if acl.identify_by == "username" and not (self.auth and self.auth.dictionary_file):
            raise ConfigError(
                "access control by user name needs user/password authentication "
                "(auth.dictionary_file on the coordinator)"
            )
        if not (acl.workers or acl.operators):
            raise ConfigError("access control lists no worker and no operator: nobody could use the farm")


# --- exposure: closed by default (issue 17, finding 7) -----------------------------------------
#: What a coordinator that listens off loopback without client authentication says on every start.
INSECURE_WARNING = (
    "INSECURE: the coordinator listens on {where} with no client authentication{tls}: anyone who "
    "can reach that port can submit and cancel campaigns, read the whole memory with `farm query`, "
    "forge results that are stored as real evaluations, and answer other workers' jobs. Use it only "
    "on a network you fully trust; docs/security.md says how to close it (mTLS or user/password + "
    "access control)."
)


def is_loopback_endpoint(endpoint: str) -> bool:
    """``tcp/127.0.0.1:7447``, ``tls/localhost:1``, ``tcp/[::1]:7447``, a unix socket: only this
    machine can reach it. Anything else (``0.0.0.0``, ``[::]``, a LAN address or host name) is not."""
    import ipaddress

    proto, _, addr = endpoint.partition("/")
    if proto.startswith("unixsock"):
        return True
    addr = addr.split("#", 1)[0]
    host = addr.rsplit(":", 1)[0] if ":" in addr else addr
    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def authenticates_clients(security: SecurityConfig | None) -> bool:
    """The router admits only clients that prove who they are (mutual TLS or user/password)."""
    if security is None:
        return False
    return bool((security.tls is not None and security.tls.mtls) or security.auth is not None)


def check_exposure(listen: Sequence[str], security: SecurityConfig | None, insecure: bool) -> str | None:
    """Closed by default: a coordinator listening on anything but loopback needs a security
    config that authenticates clients (mTLS or user/password), or ``insecure=True``. Returns the
    warning to print on every start (``None``: nothing exposed without authentication); raises
    :class:`ConfigError` (with what to do) when it is refused."""
    exposed = [ep for ep in listen if not is_loopback_endpoint(ep)]
    if not exposed or authenticates_clients(security):
        return None
    where = ", ".join(exposed)
    tls = " (TLS encrypts, but admits any client)" if security is not None and security.tls is not None else " and no TLS"
    if not insecure:
        raise ConfigError(
            f"refusing to listen on {where} without client authentication{tls}: anyone on the network "
            "could submit campaigns, read the memory and forge results. Give --security FILE with "
            "mtls: true or auth (docs/security.md), listen on loopback only (the default, "
            "tcp/127.0.0.1:7447), or pass --insecure to accept the risk on a network you fully trust"
        )
    return INSECURE_WARNING.format(where=where, tls=tls)


# --------------------------------------------------------------------------------------------
# access-control policy
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Rule:
    id: str
    flows: tuple[str, ...]
    messages: tuple[str, ...]
    key_exprs: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "permission": "allow",
            "flows": list(self.flows),
            "messages": list(self.messages),
            "key_exprs": list(self.key_exprs),
        }


@dataclass
class _Policy:
    rules: list[_Rule] = field(default_factory=list)
    subjects: list[dict[str, Any]] = field(default_factory=list)
    policies: list[dict[str, Any]] = field(default_factory=list)

    def add(self, subject_id: str, names: list[str], by: IdentifyBy, rules: list[_Rule]) -> None:
        self.subjects.append({"id": subject_id, ("cert_common_names" if by == "cert_common_name" else "usernames"): names})
        self.rules.extend(rules)
        self.policies.append({"id": f"policy-{subject_id}", "subjects": [subject_id], "rules": [r.id for r in rules]})


def farm_acl_policy(acl: AccessControlSettings, layout: KeyLayout = DEFAULT_KEYS) -> dict[str, Any]:
    """The ``access_control`` section of the router (the coordinator), default deny.

    Flows are seen from the router: *ingress* is what a client sends, *egress* what the router
    forwards to it. Grants (everything else is denied, and Zenoh drops it silently):

    - worker ``ID`` (identity ``worker.ID``): declare queryables and send replies on its own job
      keys ``bofarm/v1/worker/ID/**`` and receive queries there; declare its liveliness token
      ``bofarm/v1/liveliness/worker/ID/**`` (``keys.worker_liveliness``); query ``bofarm/v1/asset/*`` and receive the replies;
      see the coordinator's liveliness token.
    - operator ``NAME`` (identity ``operator.NAME``): query the control keys ``bofarm/v1/control/{submit,cancel,status,list,query}``
      and receive the replies; see the coordinator's liveliness token.
    - coordinator identities: every message, both flows, on ``bofarm/v1/**`` (only needed when
      the coordinator is itself a client of a separate router; as the router it is not filtered).
    """
    by = acl.identify_by
    p = _Policy()
    coord_seen = [
        _Rule("coordinator-liveliness-in", ("ingress",), ("liveliness_query", "declare_liveliness_subscriber"), (layout.coordinator_liveliness,)),
        _Rule("coordinator-liveliness-out", ("egress",), ("liveliness_token", "reply"), (layout.coordinator_liveliness,)),
        # the version hello (keys.HELLO): every known identity may ask which protocol version the
        # coordinator speaks, so a version skew is refused with a message instead of silence, and
        # see the coordinator's presence token there (a worker says the hello again when it appears)
        _Rule("hello-in", ("ingress",), ("query", "declare_liveliness_subscriber", "liveliness_query"), (keys.HELLO,)),
        _Rule("hello-out", ("egress",), ("reply", "liveliness_token"), (keys.HELLO,)),
    ]
    p.rules.extend(coord_seen)
    seen_by: list[str] = []
    for w in acl.workers:
        jobs = layout.for_worker(layout.worker_jobs, w)
        sid = f"worker-{w}"
        p.add(sid, [identity("worker", w)], by, [
            _Rule(f"{sid}-serve-in", ("ingress",), ("declare_queryable", "reply"), (jobs,)),
            _Rule(f"{sid}-serve-out", ("egress",), ("query",), (jobs,)),
            _Rule(f"{sid}-liveliness", ("ingress",), ("liveliness_token",), (layout.for_worker(layout.worker_liveliness, w),)),
        ])
    if acl.workers:
        sid = "workers"
        p.subjects.append({"id": sid, ("cert_common_names" if by == "cert_common_name" else "usernames"): [identity("worker", w) for w in acl.workers]})
        p.rules.extend([
            _Rule("assets-in", ("ingress",), ("query",), (layout.assets,)),
            _Rule("assets-out", ("egress",), ("reply",), (layout.assets,)),
        ])
        p.policies.append({"id": "policy-workers-assets", "subjects": [sid], "rules": ["assets-in", "assets-out"]})
        seen_by.append(sid)
    if acl.operators:
        sid = "operators"
        p.add(sid, [identity("operator", o) for o in acl.operators], by, [
            _Rule("control-in", ("ingress",), ("query",), layout.control),
            _Rule("control-out", ("egress",), ("reply",), layout.control),
        ])
        seen_by.append(sid)
    if acl.coordinators:
        p.add("coordinators", list(acl.coordinators), by, [
            _Rule("coordinator-all", ("ingress", "egress"), ACL_MESSAGES, (layout.everything,)),
        ])
    # everyone known may see whether the coordinator is alive (lets the CLI tell "down" from "denied")
    p.policies.append({"id": "policy-coordinator-liveliness", "subjects": seen_by, "rules": [r.id for r in coord_seen]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [r.to_json() for r in p.rules],
        "subjects": p.subjects,
        "policies": p.policies,
    }


# --------------------------------------------------------------------------------------------
# silent denial -> a clear message
# --------------------------------------------------------------------------------------------
def explain_no_reply(
    key: str,
    identity_name: str | None,
    *,
    timeout_s: float | None = None,
    coordinator_alive: bool | None = None,
    endpoint: str | None = None,
) -> str:
    """The CLI message for a request that got no reply (Zenoh drops denied traffic silently).

    ``coordinator_alive`` is the result of :func:`probe_coordinator` (``None`` = not probed):
    when the coordinator's liveliness token is visible but the request got no reply, access
    control is the likely cause.
    """
    who = identity_name or "unknown identity: no certificate/user configured"
    within = f" within {timeout_s:g} s" if timeout_s is not None else ""
    at = f" at {endpoint}" if endpoint else ""
    head = f"no reply from the coordinator{at} on {key}{within}"
    if coordinator_alive:
        cause = (
            f"the coordinator is running (its liveliness token is visible), so access control most "
            f"probably denied this identity ({who}): Zenoh drops denied requests without an error"
        )
    elif coordinator_alive is False:
        cause = (
            f"either it is not running (its liveliness token is not visible either), or access "
            f"control denied this identity ({who}) everything"
        )
    else:
        cause = (
            f"either it is not running, or access control denied this identity ({who}): Zenoh "
            "drops denied requests without an error"
        )
    todo = (
        "Check that the coordinator runs (`systemctl status bofarm-coordinator`, `journalctl -u "
        "bofarm-coordinator`); that this identity is listed under access_control.operators (or "
        "workers) in the coordinator's security config and that the certificate/user you use is "
        "the one you think (`farm certs show CERT`); and that both sides speak the same protocol "
        "version (keys bofarm/v1/...). See docs/operations.md, 'Troubleshooting'."
    )
    return f"{head}: {cause}. {todo}"


def probe_coordinator(session: zenoh.Session, layout: KeyLayout = DEFAULT_KEYS, timeout_s: float = 1.0) -> bool:
    """Whether the coordinator's liveliness token is visible from ``session``.

    Every farm identity may see it (see :func:`farm_acl_policy`), so ``True`` plus a missing
    reply means "denied", not "down". The coordinator declares the token
    ``KeyLayout.coordinator_liveliness`` while it serves.
    """
    replies = session.liveliness().get(layout.coordinator_liveliness, timeout=timeout_s)
    return any(r.ok is not None for r in replies)


def get_or_explain(
    session: zenoh.Session,
    key: str,
    payload: bytes | None = None,
    *,
    timeout_s: float = 5.0,
    identity_name: str | None = None,
    layout: KeyLayout = DEFAULT_KEYS,
    endpoint: str | None = None,
) -> list[bytes]:
    """``session.get(key)``; the payloads of the replies, or :class:`NoReplyError` explained.

    An error reply (``reply.err``) becomes a :class:`shared.errors.TransportError` carrying the
    peer's message.
    """
    from shared.errors import TransportError

    replies = list(session.get(key, payload=payload, timeout=timeout_s))
    if not replies:
        alive = probe_coordinator(session, layout, timeout_s=min(1.0, timeout_s))
        raise NoReplyError(
            explain_no_reply(key, identity_name, timeout_s=timeout_s, coordinator_alive=alive, endpoint=endpoint)
        )
    out: list[bytes] = []
    for r in replies:
        if r.ok is not None:
            out.append(r.ok.payload.to_bytes())
        else:
            raise TransportError(f"the coordinator answered {key} with an error: {r.err.payload.to_bytes().decode(errors='replace')}")
    return out


# --------------------------------------------------------------------------------------------
# certificates (openssl CLI)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class IssuedCert:
    """One certificate written by :func:`create_certificates`."""

    identity: str
    cert: Path
    key: Path
    created: bool  # False: it existed and was kept


@dataclass(frozen=True)
class CertBundle:
    ca_cert: Path
    ca_key: Path
    issued: tuple[IssuedCert, ...]


def _openssl() -> str:
    exe = shutil.which("openssl")
    if exe is None:
        raise ConfigError("the `openssl` command is needed to create certificates: install it (apt install openssl)")
    return exe


def _run_openssl(args: list[str]) -> str:
    try:
        res = subprocess.run([_openssl(), *args], capture_output=True, text=True, timeout=60, check=False)
    except subprocess.TimeoutExpired as e:
        raise ConfigError(f"openssl {' '.join(args[:2])} timed out") from e
    if res.returncode != 0:
        raise ConfigError(f"openssl {' '.join(args[:2])} failed: {res.stderr.strip()[-500:]}")
    return res.stdout


def _san(hosts: Iterable[str]) -> str:
    import ipaddress

    parts = []
    for h in hosts:
        try:
            ipaddress.ip_address(h)
            parts.append(f"IP:{h}")
        except ValueError:
            if not re.match(r"^[A-Za-z0-9*]([A-Za-z0-9.-]{0,251}[A-Za-z0-9])?$", h):
                raise ConfigError(f"{h!r} is neither an IP address nor a host name") from None
            parts.append(f"DNS:{h}")
    return ",".join(parts)


def _secret_file(path: Path) -> None:
    os.chmod(path, 0o600)


def create_ca(out: Path, *, days: int = 3650, name: str = "bofarm farm CA") -> tuple[Path, Path]:
    """Create ``out/ca.pem`` + ``out/ca.key`` (EC P-256, self-signed) unless they exist."""
    out.mkdir(parents=True, exist_ok=True)
    ca_cert, ca_key = out / "ca.pem", out / "ca.key"
    if ca_cert.exists() != ca_key.exists():
        raise ConfigError(f"{out} has only one of ca.pem and ca.key: restore the other or remove both")
    if not ca_cert.exists():
        _run_openssl([
            "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
            "-keyout", str(ca_key), "-out", str(ca_cert), "-days", str(days), "-subj", f"/CN={name}",
            "-addext", "basicConstraints=critical,CA:TRUE",
            "-addext", "keyUsage=critical,keyCertSign,cRLSign",
        ])
        _secret_file(ca_key)
    return ca_cert, ca_key


def issue_certificate(
    out: Path, ca_cert: Path, ca_key: Path, ident: str, sans: Sequence[str] = (), *, days: int = 825,
    overwrite: bool = False,
) -> IssuedCert:
    """Write ``out/IDENT.pem`` + ``out/IDENT.key``: CN=IDENT, signed by the CA, usable as a TLS
    server and client certificate; ``sans`` are host names / IPs the certificate is valid for
    (a name-verifying client checks the coordinator's). An existing pair is kept unless
    ``overwrite``."""
    cert, key = out / f"{ident}.pem", out / f"{ident}.key"
    if cert.exists() and key.exists() and not overwrite:
        return IssuedCert(ident, cert, key, created=False)
    with tempfile.TemporaryDirectory() as tmp:
        csr, ext = Path(tmp) / "req.csr", Path(tmp) / "ext.cnf"
        lines = [
            "basicConstraints=critical,CA:FALSE",
            "keyUsage=critical,digitalSignature,keyEncipherment",
            "extendedKeyUsage=serverAuth,clientAuth",
            f"subjectAltName={_san(list(sans) or [ident])}",
        ]
        ext.write_text("\n".join(lines) + "\n")
        _run_openssl([
            "req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
            "-keyout", str(key), "-out", str(csr), "-subj", f"/CN={ident}",
        ])
        _secret_file(key)
        serial = "0x" + os.urandom(16).hex()
        _run_openssl([
            "x509", "-req", "-in", str(csr), "-CA", str(ca_cert), "-CAkey", str(ca_key),
            "-set_serial", serial, "-days", str(days), "-extfile", str(ext), "-out", str(cert),
        ])
    return IssuedCert(ident, cert, key, created=True)


def create_certificates(
    out: Path,
    *,
    coordinator_hosts: Sequence[str],
    workers: Sequence[str] = (),
    operators: Sequence[str] = (),
    days: int = 825,
    overwrite: bool = False,
) -> CertBundle:
    """A CA (reused if ``out`` has one) and a certificate per farm member, all in ``out``.

    The coordinator's certificate (``coordinator.pem``) carries ``coordinator_hosts`` as SANs
    (DNS names and IPs that workers write in their ``tls/HOST:PORT`` endpoint); workers get
    ``worker.ID.pem``, operators ``operator.NAME.pem``. Keys are written 0600.
    """
    if not coordinator_hosts:
        raise ConfigError("give at least one coordinator host name or IP (workers verify it)")
    for w in workers:
        _check_name("worker", w)
    for o in operators:
        _check_name("operator", o)
    out = Path(out)
    ca_cert, ca_key = create_ca(out)
    issued = [issue_certificate(out, ca_cert, ca_key, identity("coordinator"), coordinator_hosts, days=days, overwrite=overwrite)]
    issued += [issue_certificate(out, ca_cert, ca_key, identity("worker", w), days=days, overwrite=overwrite) for w in workers]
    issued += [issue_certificate(out, ca_cert, ca_key, identity("operator", o), days=days, overwrite=overwrite) for o in operators]
    return CertBundle(ca_cert, ca_key, tuple(issued))


@dataclass(frozen=True)
class CertInfo:
    subject_cn: str
    issuer_cn: str
    sans: tuple[str, ...]
    not_after: str
    verified_by_ca: bool | None


def inspect_certificate(cert: Path, ca_cert: Path | None = None) -> CertInfo:
    """Common name, SANs and expiry of a PEM certificate; verification against ``ca_cert``."""
    if not Path(cert).is_file():
        raise ConfigError(f"certificate {cert} does not exist")
    text = _run_openssl(["x509", "-in", str(cert), "-noout", "-subject", "-issuer", "-enddate", "-ext", "subjectAltName", "-nameopt", "RFC2253"])
    def cn(prefix: str) -> str:
        for line in text.splitlines():
            if line.startswith(prefix):
                m = re.search(r"CN=([^,]+)", line)
                return m.group(1) if m else ""
        return ""
    end = next((line.split("=", 1)[1] for line in text.splitlines() if line.startswith("notAfter=")), "")
    sans: list[str] = []
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if "Subject Alternative Name" in line and i + 1 < len(lines):
            sans = [s.strip() for s in lines[i + 1].split(",") if s.strip()]
    verified = None
    if ca_cert is not None:
        res = subprocess.run([_openssl(), "verify", "-CAfile", str(ca_cert), str(cert)], capture_output=True, text=True, timeout=30, check=False)
        verified = res.returncode == 0
    return CertInfo(cn("subject="), cn("issuer="), tuple(sans), end, verified)


def dump_json5(entries: dict[str, Any]) -> str:
    """Entries as a readable nested JSON document (for `farm security config`; contains secrets)."""
    tree: dict[str, Any] = {}
    for path, value in entries.items():
        node = tree
        parts = path.split("/")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    return json.dumps(tree, indent=2)
