"""OPC UA certificates (made with ``cryptography``) and the loop file's security setting.

An OPC UA application instance certificate (OPC 10000-6 §6.2.2) carries the
application's URI in its subjectAltName, key usages digitalSignature,
nonRepudiation, keyEncipherment and dataEncipherment, and the extended key usage
serverAuth (a server) or clientAuth (a client).  A self-signed one is its own
issuer: it has basicConstraints ``ca = true, pathlen = 0`` and keyCertSign, so a
trust list that holds it can anchor it (as asyncua's own helper does).

:func:`make_certificate` writes a DER certificate and a PEM (PKCS #8, not
encrypted) private key; :func:`application_uri` reads the URI back, so a client
can announce the URI its certificate names.  :func:`parse_security` reads and
checks ``plant.security``; :func:`prepare_pki` lays out the plant-server's
certificate directory (its certificate, ``trusted/``, ``rejected/`` and a client
certificate to try it with).  The module does not import asyncua.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import shutil
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import rsa
from cryptography.hazmat.primitives.asymmetric.types import PrivateKeyTypes
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from loopdoctor.errors import LoopFileError, UsageError

__all__ = [
    "CLIENT_URI",
    "MODES",
    "POLICIES",
    "SERVER_URI",
    "CertificatePair",
    "Pki",
    "SecuritySettings",
    "application_uri",
    "certificate_fingerprint",
    "default_pki_dir",
    "first_der",
    "load_certificate",
    "make_certificate",
    "parse_security",
    "prepare_pki",
]

Role = Literal["server", "client"]

#: RSA key size, bits: Basic256Sha256 allows 2048–4096.
KEY_SIZE = 2048
#: Security policies and message security modes a loop file may name (asyncua's).
POLICIES: tuple[str, ...] = ("Basic256Sha256", "Aes128Sha256RsaOaep", "Aes256Sha256RsaPss")
MODES: tuple[str, ...] = ("Sign", "SignAndEncrypt")
#: Application URIs of loopdoctor's plant-server and client certificates.
SERVER_URI = "urn:loopdoctor:plant-server"
CLIENT_URI = "urn:loopdoctor:client"


@dataclass(frozen=True, slots=True)
class CertificatePair:
    """A certificate (DER) and its private key (PEM) on disk."""

    certificate: Path
    private_key: Path
    application_uri: str


def make_certificate(
    certificate: str | Path,
    private_key: str | Path,
    *,
    common_name: str,
    uri: str,
    role: Role,
    hostnames: tuple[str, ...] = (),
    days: int = 365,
) -> CertificatePair:
    """Generate a self-signed OPC UA application certificate and its key.

    Parameters
    ----------
    certificate
        Where the certificate goes, DER encoded (``.der``) or PEM (``.pem``).
    private_key
        Where the private key goes (PEM, PKCS #8, unencrypted; mode 0600).
    common_name
        The subject's CN, the application's name.
    uri
        The application URI (subjectAltName URI).
    role
        ``"server"`` (extended key usage serverAuth) or ``"client"`` (clientAuth).
    hostnames
        DNS names or IP addresses for the subjectAltName; the local host name and
        ``localhost``/``127.0.0.1`` are always added.
    days
        Validity, days from now.
    """
    key = rsa.generate_private_key(public_exponent=65537, key_size=KEY_SIZE)
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    alt: list[x509.GeneralName] = [x509.UniformResourceIdentifier(uri)]
    seen: set[str] = set()
    for host in (*hostnames, socket.gethostname(), "localhost", "127.0.0.1"):
        if not host or host in seen:
            continue
        seen.add(host)
        try:
            alt.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            alt.append(x509.DNSName(host))
    now = datetime.datetime.now(datetime.UTC)
    usage = ExtendedKeyUsageOID.SERVER_AUTH if role == "server" else ExtendedKeyUsageOID.CLIENT_AUTH
    builder = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(key.public_key()), critical=False
        )
        .add_extension(x509.SubjectAlternativeName(alt), critical=False)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=True,
                key_encipherment=True,
                data_encipherment=True,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
    )
    cert = builder.sign(key, hashes.SHA256())
    cert_path = Path(certificate)
    key_path = Path(private_key)
    cert_path.parent.mkdir(parents=True, exist_ok=True)
    key_path.parent.mkdir(parents=True, exist_ok=True)
    encoding = (
        serialization.Encoding.PEM
        if cert_path.suffix.lower() == ".pem"
        else serialization.Encoding.DER
    )
    cert_path.write_bytes(cert.public_bytes(encoding))
    pem = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(pem)
    return CertificatePair(cert_path, key_path, uri)


def load_certificate(path: str | Path) -> x509.Certificate:
    """Read a DER or PEM certificate.

    Raises
    ------
    OSError
        The file cannot be read.
    ValueError
        It is not a certificate.
    """
    data = Path(path).read_bytes()
    if data.lstrip().startswith(b"-----BEGIN"):
        return x509.load_pem_x509_certificate(data)
    return x509.load_der_x509_certificate(data)


def application_uri(cert: x509.Certificate) -> str | None:
    """The first URI of the certificate's subjectAltName, or None."""
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName)
    except x509.ExtensionNotFound:
        return None
    uris = san.value.get_values_for_type(x509.UniformResourceIdentifier)
    return uris[0] if uris else None


def certificate_fingerprint(cert: x509.Certificate) -> str:
    """SHA-256 fingerprint, hex with colons (for messages a person compares)."""
    return cert.fingerprint(hashes.SHA256()).hex(":")


@dataclass(frozen=True, slots=True)
class SecuritySettings:
    """``plant.security`` = ``POLICY,MODE,client-cert,client-key[,server-cert]``, checked.

    Attributes
    ----------
    policy, mode
        One of :data:`POLICIES`, one of :data:`MODES`.
    certificate, private_key
        The client's certificate (DER or PEM) and its unencrypted PEM/DER key.
    server_certificate
        The one certificate the server must present, or None (the one seen at
        the first connection is then pinned).
    application_uri
        The URI the client certificate names (the client announces it).
    """

    policy: str
    mode: str
    certificate: Path
    private_key: Path
    server_certificate: Path | None
    application_uri: str | None


def parse_security(text: str | None) -> SecuritySettings | None:
    """Read ``plant.security`` (relative paths from the working directory).

    Raises
    ------
    LoopFileError
        A wrong format, policy or mode; a file that is missing or unreadable; a
        private key that does not belong to the certificate.
    """
    if text is None:
        return None
    key = "plant.security"
    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in (4, 5) or parts[0] not in POLICIES or parts[1] not in MODES:
        raise LoopFileError(
            key,
            text,
            '"POLICY,MODE,client-cert,client-key[,server-cert]" with POLICY one of '
            + ", ".join(POLICIES)
            + " and MODE one of "
            + ", ".join(MODES),
        )
    cert_path, key_path = Path(parts[2]), Path(parts[3])
    cert = _read_cert(cert_path, text, "client certificate")
    private = _read_key(key_path, text)
    if _public_der(private) != cert.public_key().public_bytes(
        serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
    ):
        raise LoopFileError(key, text, f"the private key {key_path} is not that of {cert_path}")
    server = None
    if len(parts) == 5 and parts[4]:
        server = Path(parts[4])
        _read_cert(server, text, "server certificate")
    return SecuritySettings(
        policy=parts[0],
        mode=parts[1],
        certificate=cert_path,
        private_key=key_path,
        server_certificate=server,
        application_uri=application_uri(cert),
    )


def _read_cert(path: Path, text: str, what: str) -> x509.Certificate:
    try:
        return load_certificate(path)
    except OSError as exc:
        reason = "no such file" if isinstance(exc, FileNotFoundError) else str(exc)
        raise LoopFileError("plant.security", text, f"the {what} {path}: {reason}") from None
    except ValueError:
        raise LoopFileError(
            "plant.security", text, f"the {what} {path} is not a DER or PEM certificate"
        ) from None


def _read_key(path: Path, text: str) -> PrivateKeyTypes:
    try:
        data = path.read_bytes()
    except OSError as exc:
        reason = "no such file" if isinstance(exc, FileNotFoundError) else str(exc)
        raise LoopFileError("plant.security", text, f"the private key {path}: {reason}") from None
    try:
        if data.lstrip().startswith(b"-----BEGIN"):
            return serialization.load_pem_private_key(data, password=None)
        return serialization.load_der_private_key(data, password=None)
    except (ValueError, TypeError):
        raise LoopFileError(
            "plant.security",
            text,
            f"the private key {path} is not an unencrypted PEM or DER private key",
        ) from None


def _public_der(key: PrivateKeyTypes) -> bytes:
    return key.public_key().public_bytes(
        serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
    )


def first_der(data: bytes) -> bytes:
    """The first certificate of a DER chain (its length from the outer SEQUENCE)."""
    if len(data) < 4 or data[0] != 0x30:
        return data
    n = data[1]
    if n < 0x80:
        return data[: 2 + n]
    size = n & 0x7F
    return data[: 2 + size + int.from_bytes(data[2 : 2 + size], "big")]


@dataclass(frozen=True, slots=True)
class Pki:
    """The server's certificate store (a directory).

    Attributes
    ----------
    server_cert, server_key
        The server's certificate (DER) and private key (PEM).
    trusted
        Directory of trusted client certificates (DER or PEM).
    rejected
        Where client certificates the server turned away are copied.
    client_cert, client_key
        A client certificate made (and trusted) for trying the server out.
    """

    root: Path
    server_cert: Path
    server_key: Path
    trusted: Path
    rejected: Path
    client_cert: Path
    client_key: Path

    def security_string(self, mode: str = "SignAndEncrypt") -> str:
        """The loop file's ``plant.security`` for the generated client certificate."""
        return f"Basic256Sha256,{mode},{self.client_cert},{self.client_key},{self.server_cert}"


def default_pki_dir() -> Path:
    """The plant-server's certificate directory when none is given: the user's state directory.

    ``$XDG_STATE_HOME/loopdoctor/pki``, or ``~/.local/state/loopdoctor/pki``
    (XDG Base Directory Specification): private keys do not belong next to a
    checkout or in the working directory.
    """
    state = os.environ.get("XDG_STATE_HOME")
    base = Path(state) if state and Path(state).is_absolute() else Path.home() / ".local" / "state"
    return base / "loopdoctor" / "pki"


def prepare_pki(root: str | Path, *, hostnames: tuple[str, ...] = ()) -> Pki:
    """Create what is missing of a PKI directory and return its paths.

    The server certificate and key, and a trusted client certificate and key,
    are generated on first use and kept afterwards.
    """
    r = Path(root).absolute()
    pki = Pki(
        root=r,
        server_cert=r / "server-cert.der",
        server_key=r / "server-key.pem",
        trusted=r / "trusted",
        rejected=r / "rejected",
        client_cert=r / "client-cert.der",
        client_key=r / "client-key.pem",
    )
    try:
        pki.trusted.mkdir(parents=True, exist_ok=True)
        pki.rejected.mkdir(parents=True, exist_ok=True)
        if not (pki.server_cert.exists() and pki.server_key.exists()):
            make_certificate(
                pki.server_cert,
                pki.server_key,
                common_name="loopdoctor plant-server",
                uri=SERVER_URI,
                role="server",
                hostnames=hostnames,
            )
        if not (pki.client_cert.exists() and pki.client_key.exists()):
            make_certificate(
                pki.client_cert,
                pki.client_key,
                common_name="loopdoctor client",
                uri=CLIENT_URI,
                role="client",
            )
            shutil.copyfile(pki.client_cert, pki.trusted / pki.client_cert.name)
    except OSError as exc:
        raise UsageError(f"--pki {r}: cannot create the certificate store: {exc}") from None
    return pki
