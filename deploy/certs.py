"""Fleet certificates: one CA per fleet and one certificate per robot, router and operator.

Zenoh's TLS links are mutually authenticated with these (``enable_mtls``), and the access-control
policy picks its subject by the certificate's common name:

- robot N: CN = "N" (the robot id), SAN = its host name and address; the agent and the bridge of
  a robot share it;
- router R: CN = "router-R", SAN = its host name and address;
- operator: CN = "operator", no SAN (it only connects; it may read the fleet, never write).

Layout of a certificate folder (the CA key never leaves it; bundles get only the CA certificate
and their own pair)::

    ca.crt  ca.key  robot-N.crt  robot-N.key  router-R.crt  router-R.key  operator.crt  operator.key

``ensure_certs`` keeps what is valid and issues only what is missing or stale (another CA, other
names, expiring within 30 days), so adding a robot does not re-key the fleet.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from dataclasses import dataclass, field
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from .inventory import Inventory

OPERATOR_CN = "operator"
CA_DAYS = 3650
LEAF_DAYS = 730
RENEW_DAYS = 30


def router_cn(name: str) -> str:
    return f"router-{name}"


@dataclass(frozen=True)
class CertificateSubject:
    """Subject of one leaf certificate: its common name and subject alternative names."""

    stem: str                      # file stem in the certificate folder
    cn: str                        # common name: the robot id, router-R or operator
    dns: tuple[str, ...] = ()      # SAN host names
    ips: tuple[str, ...] = ()      # SAN IP addresses


@dataclass
class CertSet:
    """Paths of a fleet's certificates; ``issued`` and ``kept`` list the stems of this run."""

    folder: Path
    issued: list[str] = field(default_factory=list)
    kept: list[str] = field(default_factory=list)

    @property
    def ca(self) -> Path:
        return self.folder / "ca.crt"

    def cert(self, stem: str) -> Path:
        return self.folder / f"{stem}.crt"

    def key(self, stem: str) -> Path:
        return self.folder / f"{stem}.key"


def _names(host: str, address: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    dns, ips = [], []
    for name in dict.fromkeys((host, address)):
        try:
            ips.append(str(ipaddress.ip_address(name)))
        except ValueError:
            dns.append(name.rstrip("."))
    return tuple(dns), tuple(ips)


def certificate_subjects(inv: Inventory) -> list[CertificateSubject]:
    """Every leaf certificate the fleet needs."""
    out = []
    for r in inv.robots:
        dns, ips = _names(r.hostname, r.address)
        out.append(CertificateSubject(f"robot-{r.id}", str(r.id), dns, ips))
    for router in inv.routers:
        dns, ips = _names(router.hostname, router.address)
        out.append(CertificateSubject(f"router-{router.name}", router_cn(router.name), dns, ips))
    out.append(CertificateSubject("operator", OPERATOR_CN))
    return out


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _write_key(path: Path, key) -> None:
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def make_ca(common_name: str, days: int = CA_DAYS):
    """A new self-signed CA: (private key, certificate)."""
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    now = _now()
    cert = (x509.CertificateBuilder()
            .subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False,
                                         encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def issue(ca_key, ca_cert: x509.Certificate, subject: CertificateSubject, days: int = LEAF_DAYS):
    """A leaf certificate for ``subject`` signed by the CA, usable as TLS server and client."""
    key = ec.generate_private_key(ec.SECP256R1())
    now = _now()
    b = (x509.CertificateBuilder()
         .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject.cn)]))
         .issuer_name(ca_cert.subject).public_key(key.public_key())
         .serial_number(x509.random_serial_number())
         .not_valid_before(now - dt.timedelta(minutes=5))
         .not_valid_after(min(now + dt.timedelta(days=days), ca_cert.not_valid_after_utc))
         .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
         .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False,
                                      content_commitment=False, key_encipherment=False,
                                      data_encipherment=False, key_agreement=False,
                                      encipher_only=False, decipher_only=False), critical=True)
         .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                               ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
         .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                        critical=False))
    san = [x509.DNSName(d) for d in subject.dns] + \
          [x509.IPAddress(ipaddress.ip_address(i)) for i in subject.ips]
    if san:
        b = b.add_extension(x509.SubjectAlternativeName(san), critical=False)
    return key, b.sign(ca_key, hashes.SHA256())


def _load_cert(path: Path) -> x509.Certificate | None:
    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except (OSError, ValueError):
        return None


def describe(cert: x509.Certificate) -> tuple[str, tuple[str, ...], tuple[str, ...]]:
    """(CN, DNS names, IP addresses) of a certificate."""
    cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        dns = tuple(san.get_values_for_type(x509.DNSName))
        ips = tuple(str(i) for i in san.get_values_for_type(x509.IPAddress))
    except x509.ExtensionNotFound:
        dns, ips = (), ()
    value = cn[0].value if cn else ""
    # cryptography types attribute values as str | bytes; only X500UniqueIdentifier holds bytes
    return (value.decode() if isinstance(value, bytes) else value), dns, ips


def _current(path: Path, ca_cert: x509.Certificate, subject: CertificateSubject) -> bool:
    cert = _load_cert(path)
    if cert is None or not path.with_suffix(".key").is_file():
        return False
    try:
        cert.verify_directly_issued_by(ca_cert)
    except (ValueError, TypeError, Exception):  # another CA or a broken signature
        return False
    cn, dns, ips = describe(cert)
    if (cn, set(dns), set(ips)) != (subject.cn, set(subject.dns), set(subject.ips)):
        return False
    return cert.not_valid_after_utc - _now() > dt.timedelta(days=RENEW_DAYS)


def ensure_certs(inv: Inventory, folder: str | Path, days: int = LEAF_DAYS) -> CertSet:
    """Make the fleet CA (if absent) and every certificate the inventory needs (if absent or
    stale) in ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    out = CertSet(folder)
    ca_crt, ca_key_path = folder / "ca.crt", folder / "ca.key"
    ca_cert = _load_cert(ca_crt)
    if ca_cert is None or not ca_key_path.is_file():
        if ca_key_path.exists() or ca_crt.exists():
            raise RuntimeError(f"{folder}: ca.crt and ca.key must both be present and readable "
                               "(remove both to make a new CA, then re-issue every certificate)")
        ca_key, ca_cert = make_ca(f"swarm fleet {inv.fleet} CA")
        _write_key(ca_key_path, ca_key)
        _write_cert(ca_crt, ca_cert)
        out.issued.append("ca")
    else:
        ca_key = serialization.load_pem_private_key(ca_key_path.read_bytes(), password=None)
        out.kept.append("ca")
    for subject in certificate_subjects(inv):
        if _current(out.cert(subject.stem), ca_cert, subject):
            out.kept.append(subject.stem)
            continue
        key, cert = issue(ca_key, ca_cert, subject, days)
        _write_key(out.key(subject.stem), key)
        _write_cert(out.cert(subject.stem), cert)
        out.issued.append(subject.stem)
    return out
