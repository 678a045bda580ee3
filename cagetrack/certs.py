"""Certificates for Zenoh over TLS with mutual authentication: one CA per deployment, one key
and certificate per process role.

Layout written by :func:`make_deployment` (``cagetrack certs DIR --names router,vehicle,gcs,sim``)::

    DIR/ca/ca.pem         the deployment's CA certificate (trust anchor)
    DIR/ca/ca-key.pem     the CA's private key: only needed to sign more; keep it off the vehicles
    DIR/<role>/ca.pem     copy of the CA certificate (each role's folder is self-contained)
    DIR/<role>/cert.pem   the role's certificate, signed by the CA; subject CN = the role
    DIR/<role>/key.pem    the role's private key (PKCS#8 PEM)

Every file is mode 0600, every folder 0700. Keys are EC P-256 (ECDSA with SHA-256), which
zenoh's rustls accepts for both TLS sides. The common name is what the router's access
control matches (``cert_common_names``: ``docs/zenoh-router-tls.json5``); the subject
alternative names are the host names and addresses the process is reached at (a client
checks the router's against the name it connects to).

A process is given its certificates by the environment variable :data:`CERTS_ENV`: either a
role's folder (``DIR/vehicle``, as mounted in a container) or the deployment folder, from
which the process takes its own role's subfolder (:func:`role_dir`). :func:`zenoh_tls_settings`
turns a role folder into zenoh's ``transport/link/tls`` settings.

Only :func:`make_deployment` and the helpers it calls import ``cryptography``; reading paths
does not (the link opens sessions without it).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cagetrack.errors import CagetrackError

#: Environment variable naming the certificate folder of a process (a role's or the deployment's).
CERTS_ENV = "CAGETRACK_ZENOH_CERTS"
#: The roles of the deployment and their certificate common names (the ACL's subjects).
DEFAULT_NAMES = ("router", "vehicle", "gcs", "sim")
#: Host names and addresses every certificate carries (loopback use, tests).
DEFAULT_HOSTS = ("localhost", "127.0.0.1", "::1")
CA_DIR = "ca"
CA_CERT, CA_KEY = "ca.pem", "ca-key.pem"
CERT, KEY = "cert.pem", "key.pem"
_NAME = re.compile(r"^[a-z][a-z0-9-]{0,62}$")


class CertsError(CagetrackError):
    """Certificates that cannot be made or found (bad name, existing files, missing folder)."""


def _check_name(name: str) -> str:
    if not _NAME.match(name) or name == CA_DIR:
        raise CertsError(f"bad role name {name!r}: lower-case letters, digits and '-', starting with a "
                         f"letter, not {CA_DIR!r}")
    return name


def _write_private(path: Path, data: bytes, force: bool) -> None:
    """Write ``data`` to ``path`` as mode 0600 from the start (never world-readable, even briefly)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW | (0 if force else os.O_EXCL)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise CertsError(f"{path} exists: not overwritten (use --force)") from None
    except OSError as exc:  # e.g. a symbolic link in the key's place (never followed)
        raise CertsError(f"cannot write {path}: {exc}") from exc
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.chmod(path, 0o600)  # an existing file overwritten with --force keeps its old mode otherwise


def _san(hosts: Sequence[str]) -> Any:
    from cryptography import x509

    names: list[x509.GeneralName] = []
    for h in dict.fromkeys(hosts):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(names)


def _new_key() -> Any:
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _key_pem(key: Any) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                   serialization.NoEncryption()))


def _cert_pem(cert: Any) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return bytes(cert.public_bytes(serialization.Encoding.PEM))


def _make_ca(common_name: str, days: int) -> tuple[Any, Any]:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import NameOID

    key = _new_key()
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    now = dt.datetime.now(dt.UTC)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                         crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def _make_leaf(role: str, hosts: Sequence[str], ca_key: Any, ca_cert: Any, days: int) -> tuple[Any, Any]:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key = _new_key()
    now = dt.datetime.now(dt.UTC)
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, role)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False, key_cert_sign=False,
                                         crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
            # both: the router serves, the others connect, a listening ground station does both
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(_san([role, *hosts]), critical=False)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    return key, cert


def make_deployment(out_dir: Path, names: Sequence[str] = DEFAULT_NAMES, hosts: Sequence[str] = (),
                    days: int = 365, force: bool = False, ca_name: str = "cagetrack deployment CA") -> list[Path]:
    """Make a CA and, per role in ``names``, a key and a certificate signed by it.

    Parameters
    ----------
    out_dir : Path
        The deployment folder (created, mode 0700).
    names : sequence of str
        Roles; each certificate's common name (what the ACL matches) and one of its DNS names.
    hosts : sequence of str
        Extra host names / IP addresses for every certificate's subject alternative names
        (e.g. the docker service names), besides :data:`DEFAULT_HOSTS`.
    days : int
        Validity from now (>= 1).
    force : bool
        Overwrite existing files (otherwise any existing file is refused before anything is written).

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    CertsError
        A bad role name or host, ``days`` < 1, or existing files without ``force``.
    """
    roles = [_check_name(n.strip()) for n in names]
    if not roles:
        raise CertsError("no role names given")
    if len(set(roles)) != len(roles):
        raise CertsError(f"duplicate role names in {roles}")
    if days < 1:
        raise CertsError(f"days {days} must be >= 1")
    all_hosts = [*DEFAULT_HOSTS, *(h.strip() for h in hosts if h.strip())]
    for h in all_hosts:
        if not re.match(r"^[A-Za-z0-9.:-]+$", h):
            raise CertsError(f"bad host name or address {h!r}")
    targets = [out_dir / CA_DIR / CA_CERT, out_dir / CA_DIR / CA_KEY]
    for r in roles:
        targets += [out_dir / r / CA_CERT, out_dir / r / CERT, out_dir / r / KEY]
    existing = [p for p in targets if p.exists()]
    if existing and not force:
        raise CertsError(f"{existing[0]} exists ({len(existing)} of the files): not overwritten (use --force)")
    out_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    ca_key, ca_cert = _make_ca(ca_name, days)
    ca_pem = _cert_pem(ca_cert)
    written: list[Path] = []

    def put(path: Path, data: bytes) -> None:
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        os.chmod(path.parent, 0o700)
        _write_private(path, data, force)
        written.append(path)

    put(out_dir / CA_DIR / CA_CERT, ca_pem)
    put(out_dir / CA_DIR / CA_KEY, _key_pem(ca_key))
    for r in roles:
        key, cert = _make_leaf(r, all_hosts, ca_key, ca_cert, days)
        put(out_dir / r / CA_CERT, ca_pem)
        put(out_dir / r / CERT, _cert_pem(cert))
        put(out_dir / r / KEY, _key_pem(key))
    return written


def role_dir(base: Path, role: str) -> Path:
    """The folder holding ``role``'s certificates: ``base`` itself if it holds a certificate
    (a role's folder, as mounted in a container), else ``base/role`` (a deployment folder).

    Raises
    ------
    CertsError
        Neither holds ``cert.pem``, ``key.pem`` and ``ca.pem``.
    """
    for d in (base, base / role):
        if (d / CERT).is_file():
            missing = [f for f in (CA_CERT, KEY) if not (d / f).is_file()]
            if missing:
                raise CertsError(f"{d}: {', '.join(missing)} missing beside {CERT}")
            return d
    raise CertsError(f"no certificates for role {role!r} in {base} (expected {base / CERT} or {base / role / CERT}; "
                     f"make them with: cagetrack certs DIR --names ...)")


def zenoh_tls_settings(directory: Path) -> dict[str, Any]:
    """zenoh 1.x ``transport/link/tls`` settings (key -> value) for a role folder: this role's
    key and certificate on both sides (listening and connecting), the deployment CA as the
    only anchor for client certificates, mutual authentication on, server names checked."""
    d = directory.resolve()
    return {
        "root_ca_certificate": str(d / CA_CERT),
        "listen_private_key": str(d / KEY),
        "listen_certificate": str(d / CERT),
        "connect_private_key": str(d / KEY),
        "connect_certificate": str(d / CERT),
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }


def certs_from_env(role: str) -> dict[str, Any] | None:
    """The TLS settings of ``role`` from :data:`CERTS_ENV`, or None when it is unset or empty."""
    base = os.environ.get(CERTS_ENV, "").strip()
    if not base:
        return None
    return zenoh_tls_settings(role_dir(Path(base), role))
