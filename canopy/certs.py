"""``canopy certs init|issue``: the project CA and its leaf certificates, for the secure bus.

``init DIR`` makes a CA (``DIR/ca.pem``, ``DIR/ca.key``) and one leaf certificate per stack
process — Common Names ``sim``, ``onboard.<vid>`` (one per vehicle), ``ground``,
``recorder``, ``supervisor`` — as ``DIR/<cn>.pem`` and ``DIR/<cn>.key``. ``issue NAME --role
observer|operator`` signs a certificate for an outside client with the same CA and writes
``OUT/NAME.pem``, ``OUT/NAME.key`` and a copy of ``OUT/ca.pem``; its Common Name is the
role's (see :func:`protocol.security.client_common_name`), which is what the access control
matches.

What rustls (inside Zenoh) accepts, checked on this machine: a CA separate from the leaves
(a self-signed certificate used as a server certificate is rejected), EC P-256 keys, SHA-256
signatures, SAN ``DNS:localhost`` and ``IP:127.0.0.1`` (a TLS endpoint's host is checked
against it; ``init --host`` adds the names a hub on another address is reached by), a
Common Name on every leaf, and both server and client authentication in the
extended key usage (every process is a TLS server for its listener and a client for the
links it opens). Private keys are written with mode 0600.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import logging
import os
import shutil
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from protocol.security import (
    CA_CERT_FILE,
    CA_KEY_FILE,
    CLIENT_ROLES,
    check_cert_name,
    client_common_name,
    stack_common_names,
)

logger = logging.getLogger(__name__)

CA_VALID_DAYS = 3650
"""Lifetime of the CA, days."""
LEAF_VALID_DAYS = 825
"""Lifetime of a leaf certificate, days."""
CLOCK_SKEW = dt.timedelta(minutes=5)
"""Leaves are valid from this long before now, so a slightly slow clock accepts them."""
ORGANIZATION = "canopy"


class CertsError(RuntimeError):
    """A certificate folder is missing, incomplete or unreadable."""


@dataclass(frozen=True, slots=True)
class Authority:
    """The project CA: its certificate and private key."""

    cert: x509.Certificate
    key: ec.EllipticCurvePrivateKey


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    """Write a PEM private key readable by its owner only (mode 0600, set at creation)."""
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as handle:
        handle.write(data)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def create_authority(common_name: str = "canopy CA") -> Authority:
    """A new CA: EC P-256, BasicConstraints ``ca=True``, may sign certificates only."""
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, ORGANIZATION),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    now = _now()
    cert = (x509.CertificateBuilder()
            .subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - CLOCK_SKEW)
            .not_valid_after(now + dt.timedelta(days=CA_VALID_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, key_cert_sign=True, crl_sign=True,
                                         encipher_only=False, decipher_only=False),
                           critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))
    return Authority(cert, key)


def subject_alternative_names(hosts: Iterable[str] = ()) -> list[x509.GeneralName]:
    """``DNS:localhost``, ``IP:127.0.0.1`` and each extra host (an IP address or a DNS name)."""
    names: list[x509.GeneralName] = [x509.DNSName("localhost"),
                                     x509.IPAddress(ipaddress.IPv4Address("127.0.0.1"))]
    for host in hosts:
        try:
            name: x509.GeneralName = x509.IPAddress(ipaddress.ip_address(host))
        except ValueError:
            name = x509.DNSName(host)
        if name not in names:
            names.append(name)
    return names


def issue_leaf(authority: Authority, common_name: str, unit: str | None = None,
               valid_days: int = LEAF_VALID_DAYS, hosts: Iterable[str] = ()
               ) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """A leaf certificate for ``common_name`` signed by ``authority``, and its new key.

    SAN ``DNS:localhost``, ``IP:127.0.0.1`` and ``hosts`` (the names a TLS listener is reached
    by: a link's host is checked against them); extended key usage server and client auth;
    ``unit`` (the Organizational Unit) names a client; ``valid_days``: lifetime, days.
    """
    key = ec.generate_private_key(ec.SECP256R1())
    now = _now()
    ca_ski = authority.cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier)
    subject = [x509.NameAttribute(NameOID.ORGANIZATION_NAME, ORGANIZATION)]
    if unit is not None:
        subject.append(x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, unit))
    subject.append(x509.NameAttribute(NameOID.COMMON_NAME, common_name))
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name(subject))
            .issuer_name(authority.cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - CLOCK_SKEW)
            .not_valid_after(now + dt.timedelta(days=valid_days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=True, key_cert_sign=False, crl_sign=False,
                                         encipher_only=False, decipher_only=False),
                           critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.SubjectAlternativeName(subject_alternative_names(hosts)),
                           critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(
                ca_ski.value), critical=False)
            .sign(authority.key, hashes.SHA256()))
    return cert, key


def load_authority(certs_dir: Path) -> Authority:
    """The CA of a folder made by :func:`init_certs`."""
    cert_path, key_path = certs_dir / CA_CERT_FILE, certs_dir / CA_KEY_FILE
    if not cert_path.is_file() or not key_path.is_file():
        raise CertsError(f"{certs_dir} holds no CA ({CA_CERT_FILE} and {CA_KEY_FILE}); "
                         f"run `canopy certs init {certs_dir}`")
    try:
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
    except ValueError as exc:
        raise CertsError(f"cannot read the CA in {certs_dir}: {exc}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise CertsError(f"{key_path} is not an EC private key")
    return Authority(cert, key)


def write_leaf(authority: Authority, common_name: str, out_dir: Path,
               name: str | None = None, hosts: Iterable[str] = ()) -> Path:
    """Issue a leaf for ``common_name`` into ``out_dir/<name>.pem|.key``; return the .pem path.

    A ``name`` other than the Common Name is kept in the certificate as its unit; ``hosts``:
    extra SANs (see :func:`issue_leaf`).
    """
    name = check_cert_name(name or common_name)
    cert, key = issue_leaf(authority, common_name, unit=None if name == common_name else name,
                           hosts=hosts)
    out_dir.mkdir(parents=True, exist_ok=True)
    _write_key(out_dir / f"{name}.key", key)
    _write_cert(out_dir / f"{name}.pem", cert)
    return out_dir / f"{name}.pem"


def _covers(cert_path: Path, hosts: Iterable[str]) -> bool:
    """True when the certificate's SANs include every host."""
    cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    return all(name in san for name in subject_alternative_names(hosts))


def init_certs(certs_dir: Path, vehicle_ids: Iterable[str] = ("cf1",),
               force: bool = False, hosts: Iterable[str] = ()) -> list[Path]:
    """Create the CA and every stack process's leaf in ``certs_dir``; return the files written.

    An existing CA is kept (``force``: replaced, which invalidates every certificate it
    signed); leaves missing for the given vehicles are added, and a leaf whose SANs lack one
    of ``hosts`` (names the hub is reached by besides localhost/127.0.0.1) is re-issued.
    """
    hosts = list(hosts)
    certs_dir.mkdir(parents=True, exist_ok=True)
    os.chmod(certs_dir, 0o700)
    written: list[Path] = []
    if force or not (certs_dir / CA_CERT_FILE).is_file():
        authority = create_authority()
        _write_key(certs_dir / CA_KEY_FILE, authority.key)
        _write_cert(certs_dir / CA_CERT_FILE, authority.cert)
        written += [certs_dir / CA_CERT_FILE, certs_dir / CA_KEY_FILE]
        logger.info("created a CA in %s", certs_dir)
        force = True  # every leaf must be re-signed by the new CA
    else:
        authority = load_authority(certs_dir)
    for cn in stack_common_names(vehicle_ids):
        pem = certs_dir / f"{cn}.pem"
        if force or not pem.is_file() or not _covers(pem, hosts):
            written.append(write_leaf(authority, cn, certs_dir, hosts=hosts))
    return written


def issue_client(name: str, role: str, certs_dir: Path, out_dir: Path) -> list[Path]:
    """``canopy certs issue``: a client certificate; writes NAME.pem, NAME.key and ca.pem."""
    if role not in CLIENT_ROLES:
        raise ValueError(f"role must be one of {', '.join(CLIENT_ROLES)}, got {role!r}")
    check_cert_name(name)
    if name == Path(CA_CERT_FILE).stem:
        raise ValueError(f"a client cannot be called {name!r} (the CA's file name)")
    if out_dir.resolve() == certs_dir.resolve() and (certs_dir / f"{name}.pem").exists():
        raise ValueError(f"{certs_dir / name}.pem exists; choose another name or --out folder")
    authority = load_authority(certs_dir)
    pem = write_leaf(authority, client_common_name(role), out_dir, name=name)
    ca_copy = out_dir / CA_CERT_FILE
    if ca_copy.resolve() != (certs_dir / CA_CERT_FILE).resolve():
        shutil.copyfile(certs_dir / CA_CERT_FILE, ca_copy)
    return [pem, out_dir / f"{name}.key", ca_copy]


def common_name_of(cert_path: Path) -> str:
    """The Common Name of a PEM certificate."""
    cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if not names:
        raise CertsError(f"{cert_path} has no Common Name")
    value = names[0].value
    return value if isinstance(value, str) else value.decode()
