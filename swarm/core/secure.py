"""Authenticated runs (`swarm up --secure`): per-role credentials, the router's ACL, TLS certificates.

`generate()` writes, for one run, a user/password per process role (each agent id, proxy,
recorder, sim) into `<out>/secure/` (0600 files in a 0700 folder): one credentials file per
role for the clients, the router's password dictionary, and with TLS a fresh CA (its key is
never written) and the router's certificate. `router_acl()` is the Zenoh `access_control`
block (default deny) that lets each username put, subscribe and declare liveliness only on
its own keys (docs/architecture.md §4). The supervisor is the router's own session: Zenoh applies neither
authentication nor the ACL to it (it is no transport), so it has no credentials.
"""

from __future__ import annotations

import base64
import datetime
import ipaddress
import json
import os
import re
import secrets
import socket
from dataclasses import dataclass
from pathlib import Path

import zenoh

from swarm.core.errors import ConfigError

__all__ = [
    "CREDENTIALS_FORMAT",
    "SERVICE_ROLES",
    "Credentials",
    "SecureSetup",
    "agent_id_for",
    "agent_join",
    "agent_role",
    "apply_client",
    "as_tls",
    "generate",
    "load_credentials",
    "needs_tls",
    "role_keys",
    "router_acl",
]

CREDENTIALS_FORMAT = "swarm-credentials/1"
SERVICE_ROLES = ("proxy", "recorder", "sim")  # the agents' roles are agent-<id>
_AGENT_ROLE = re.compile(r"^agent-(\d+)$")
_LOOPBACK_NAMES = ("localhost",)


def agent_role(i: int) -> str:
    return f"agent-{i}"


@dataclass(frozen=True)
class RoleKeys:
    """What one role may do, as key expressions: put, subscribe, declare its liveliness token,
    subscribe to liveliness."""

    put: tuple[str, ...]
    sub: tuple[str, ...]
    token: tuple[str, ...]
    live_sub: tuple[str, ...] = ()


def role_keys(run: str, role: str) -> RoleKeys:
    """The keys each process really uses (agent/node.py, bridge/proxy.py, sim/node.py,
    swarm/recorder/node.py); anything else is denied."""
    r = f"swarm/{run}"
    m = _AGENT_ROLE.match(role)
    if m:
        i = int(m.group(1))
        return RoleKeys(
            put=(f"{r}/out/{i}/**", f"{r}/cmd/{i}", f"{r}/metrics/{i}"),
            sub=(f"{r}/in/{i}/**", f"{r}/control", f"{r}/sim/state"),
            token=(f"{r}/roster/{i}",),
            live_sub=(f"{r}/roster/*",),  # peers' tokens: a lost agent is never waited for
        )
    if role == "proxy":
        return RoleKeys(put=(f"{r}/in/**", f"{r}/decision/**", f"{r}/metrics/proxy"), sub=(f"{r}/out/**", f"{r}/control"), token=(f"{r}/roster/proxy",))
    if role == "recorder":
        return RoleKeys(put=(), sub=(f"{r}/**",), token=(f"{r}/roster/recorder",), live_sub=(f"{r}/roster/**",))
    if role == "sim":
        return RoleKeys(put=(f"{r}/sim/state", f"{r}/metrics/sim"), sub=(f"{r}/cmd/*", f"{r}/control"), token=(f"{r}/roster/sim",), live_sub=(f"{r}/roster/*",))
    raise ConfigError("role", role, f"one of {', '.join(SERVICE_ROLES)} or agent-<id>")


def router_acl(run: str, roles: list[str]) -> dict:
    """The router's `access_control` block: default deny, one subject per role (matched by its
    username), rules on both flows. Ingress = what the role sends to the router (puts,
    subscriber and token declarations); egress = what the router forwards to it."""
    rules, subjects, policies = [], [], []
    for role in roles:
        k = role_keys(run, role)
        mine = []

        def rule(kind: str, flow: str, messages: list[str], keys: tuple[str, ...]) -> None:
            if keys:
                rid = f"{role}:{kind}"
                rules.append({"id": rid, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": list(keys)})
                mine.append(rid)

        rule("put", "ingress", ["put"], k.put)
        # a declared publisher learns from the router which subscribers match its key (writer-side
        # filtering) and drops its puts while it knows none. The declarations it must see are the
        # subscribers' own patterns (`metrics/*`, `**`), which no narrow rule includes: without this
        # rule only the first put of a publisher gets through (zenoh 1.10). It reveals who listens
        # where, never data, and lets nobody send or receive anything more.
        rule("put-match", "egress", ["declare_subscriber"], (f"swarm/{run}/**",) if k.put else ())
        rule("subscribe", "ingress", ["declare_subscriber"], k.sub)
        rule("receive", "egress", ["put"], k.sub)
        rule("token", "ingress", ["liveliness_token"], k.token)
        rule("live-subscribe", "ingress", ["declare_liveliness_subscriber"], k.live_sub)
        rule("live-receive", "egress", ["liveliness_token"], k.live_sub)
        subjects.append({"id": role, "usernames": [role]})
        policies.append({"id": role, "rules": mine, "subjects": [role]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


# ---- credentials files ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Credentials:
    """One role's credentials file: who it is and how it reaches the router."""

    path: Path
    run: str
    role: str
    user: str
    password: str
    connect: str
    ca_pem: str | None  # the run's CA (TLS); None on a plain-TCP secure run
    run_key: str | None = None  # the key that seals the run's messages (swarm/core/seal.py), hex

    @property
    def agent_id(self) -> int | None:
        m = _AGENT_ROLE.match(self.role)
        return int(m.group(1)) if m else None


def _bad(path: Path, why: str) -> ConfigError:
    return ConfigError("--credentials", str(path), f"a readable credentials file written by `swarm up --secure` (in <out>/secure/); {why}")


def load_credentials(path: Path) -> Credentials:
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
    except FileNotFoundError:
        raise _bad(path, "the file does not exist") from None
    except PermissionError:
        raise _bad(path, "it is not readable by this user") from None
    except (OSError, UnicodeDecodeError) as e:
        raise _bad(path, f"it cannot be read ({e})") from None
    except json.JSONDecodeError as e:
        raise _bad(path, f"it is not JSON ({e})") from None
    if not isinstance(raw, dict) or raw.get("format") != CREDENTIALS_FORMAT:
        raise _bad(path, f"its 'format' is not {CREDENTIALS_FORMAT!r}")
    for k in ("run", "role", "user", "password", "connect"):
        if not isinstance(raw.get(k), str) or not raw[k]:
            raise _bad(path, f"the field {k!r} is missing or not a string")
    ca = raw.get("ca_pem")
    if ca is not None and not (isinstance(ca, str) and "BEGIN CERTIFICATE" in ca):
        raise _bad(path, "'ca_pem' is not a PEM certificate")
    rk = raw.get("run_key")
    if rk is not None and not (isinstance(rk, str) and len(rk) == 64 and all(c in "0123456789abcdef" for c in rk)):
        raise _bad(path, "'run_key' is not 64 hex digits")
    role_keys(raw["run"], raw["role"])  # an unknown role is an error here, not at the router
    return Credentials(path, raw["run"], raw["role"], raw["user"], raw["password"], raw["connect"], ca, rk)


def apply_client(conf: zenoh.Config, connect: str, creds: Credentials | None, run: str | None = None) -> None:
    """Add user/password and the run's CA to a client config; refuses mismatches up front."""
    if creds is None:
        if connect.startswith("tls/"):
            raise ConfigError("--connect", connect, "tcp/HOST:PORT, or tls/HOST:PORT with --credentials (the file holds the run's CA)")
        return
    if run is not None and creds.run != run:
        raise ConfigError("--credentials", str(creds.path), f"credentials of run {run!r} (this file is for run {creds.run!r})")
    if connect.startswith("tls/") and creds.ca_pem is None:
        raise ConfigError("--connect", connect, f"tcp/HOST:PORT: {creds.path} holds no CA, its run does not use TLS")
    conf.insert_json5("transport/auth/usrpwd/user", json.dumps(creds.user))
    conf.insert_json5("transport/auth/usrpwd/password", json.dumps(creds.password))
    if creds.ca_pem is not None:
        conf.insert_json5("transport/link/tls/root_ca_certificate_base64", json.dumps(base64.b64encode(creds.ca_pem.encode()).decode()))


def agent_join(credentials, agent_id: int | None) -> tuple[Credentials | None, int | None]:
    """(loaded credentials, the id to join as) for `swarm agent [--credentials FILE] [--id K]`."""
    creds = credentials if credentials is None or isinstance(credentials, Credentials) else load_credentials(credentials)
    return creds, agent_id_for(creds, agent_id)


def agent_id_for(creds: Credentials | None, agent_id: int | None) -> int | None:
    """The id an agent joins as: the one its credentials name (the ACL only lets it use that)."""
    if creds is None:
        return agent_id
    own = creds.agent_id
    if own is None:
        raise ConfigError("--credentials", str(creds.path), f"an agent's credentials (agent-<id>.json); this file is the {creds.role}'s")
    if agent_id is not None and agent_id != own:
        raise ConfigError("--id", agent_id, f"{own}, the id of the credentials in {creds.path} (or leave --id out)")
    return own


# ---- generation (swarm up --secure) ------------------------------------------------------------


def _host(endpoint: str) -> str:
    return endpoint.split("/", 1)[1].rsplit(":", 1)[0].strip("[]")


def needs_tls(listen: str) -> bool:
    """TLS is required once the router listens beyond loopback (passwords would cross the network)."""
    h = _host(listen)
    if h in _LOOPBACK_NAMES:
        return False
    try:
        return not ipaddress.ip_address(h).is_loopback
    except ValueError:
        return True  # a host name: assume it is reachable from elsewhere


def as_tls(endpoint: str) -> str:
    return "tls/" + endpoint.split("/", 1)[1]


@dataclass(frozen=True)
class SecureSetup:
    """What `generate` wrote for one run."""

    folder: Path
    listen: str  # the router's endpoint (tls/... with TLS)
    connect: str  # where local children connect
    tls: bool
    roles: tuple[str, ...]
    dictionary: Path
    cert: Path | None
    key: Path | None
    acl: dict

    def credentials(self, role: str) -> Path:
        return self.folder / f"{role}.json"

    def apply_router(self, conf: zenoh.Config) -> None:
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(self.dictionary)))
        if self.tls:
            conf.insert_json5("transport/link/tls/listen_certificate", json.dumps(str(self.cert)))
            conf.insert_json5("transport/link/tls/listen_private_key", json.dumps(str(self.key)))
        conf.insert_json5("access_control", json.dumps(self.acl))

    def facts(self) -> dict:
        """For summary.json: how the run was secured (never a secret)."""
        return {"auth": "usrpwd", "acl": "default deny, per-role keys", "tls": self.tls, "roles": list(self.roles), "folder": str(self.folder)}


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)  # an existing file keeps its old mode otherwise
        os.write(fd, data)
    finally:
        os.close(fd)


def _san_names(listen: str) -> list:
    from cryptography import x509

    hosts = {"localhost", "127.0.0.1", "::1"}
    h = _host(listen)
    if h in ("0.0.0.0", "::"):
        # every address: name this host and what it resolves to, so remote joiners can verify it
        hosts.add(socket.gethostname())
        try:
            hosts.update(a[4][0] for a in socket.getaddrinfo(socket.gethostname(), None))
        except OSError:
            pass
    else:
        hosts.add(h)
    out = []
    for n in sorted(hosts):
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(n)))
        except ValueError:
            out.append(x509.DNSName(n))
    return out


def _make_tls(run: str, listen: str) -> tuple[bytes, bytes, bytes]:
    """A CA for this run and the router's certificate signed by it: (ca_pem, cert_pem, key_pem)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.UTC)
    valid = (now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=30))
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"swarm run {run} CA")])
    ca = (
        x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number()).not_valid_before(valid[0]).not_valid_after(valid[1])
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False, data_encipherment=False, key_agreement=False,
                                     key_cert_sign=True, crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (
        x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"swarm run {run} router")])).issuer_name(ca_name)
        .public_key(key.public_key()).serial_number(x509.random_serial_number()).not_valid_before(valid[0]).not_valid_after(valid[1])
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.SubjectAlternativeName(_san_names(listen)), critical=False)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    pem = serialization.Encoding.PEM
    return ca.public_bytes(pem), cert.public_bytes(pem), key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())


def generate(run: str, folder: Path, listen: str, connect: str, agent_ids: range, tls: bool, run_key: str | None = None) -> SecureSetup:
    """Fresh credentials for every role of run `run` (agents `agent_ids`, local or joining); each
    file also holds `run_key`, the key that seals the run's messages (hex)."""
    folder = Path(folder).resolve()
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    roles = (*SERVICE_ROLES, *(agent_role(i) for i in agent_ids))
    if tls:
        listen, connect = as_tls(listen), as_tls(connect)
        ca_pem, cert_pem, key_pem = _make_tls(run, listen)
        cert, key = folder / "router-cert.pem", folder / "router-key.pem"
        _write_private(key, key_pem)
        _write_private(cert, cert_pem)
        _write_private(folder / "ca.pem", ca_pem)
    else:
        ca_pem, cert, key = None, None, None
    lines = []
    for role in roles:
        pw = secrets.token_urlsafe(24)  # [A-Za-z0-9_-]: no ':' or newline to break the dictionary
        lines.append(f"{role}:{pw}\n")
        creds = {"format": CREDENTIALS_FORMAT, "run": run, "role": role, "user": role, "password": pw, "connect": connect, "ca_pem": ca_pem.decode() if ca_pem else None,
                 "run_key": run_key}
        _write_private(folder / f"{role}.json", (json.dumps(creds, indent=2) + "\n").encode())
    dictionary = folder / "router-users.txt"
    _write_private(dictionary, "".join(lines).encode())
    acl = router_acl(run, list(roles))
    _write_private(folder / "router-acl.json", (json.dumps(acl, indent=2) + "\n").encode())
    return SecureSetup(folder, listen, connect, tls, roles, dictionary, cert, key, acl)
