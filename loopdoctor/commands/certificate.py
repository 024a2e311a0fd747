"""``loopdoctor certificate [--out DIR]``: a client certificate for a real plant's OPC UA server."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from loopdoctor.errors import UsageError

_EPILOG = """\
who must trust whom:
  - the plant's OPC UA server must trust loopdoctor's client certificate: give
    the server's administrator client-cert.der (or client-cert.pem, whichever
    the server wants) to put in the server's trusted-certificate store; until
    then the server refuses the secure channel (loopdoctor says so, exit 2);
  - loopdoctor must trust the server's certificate: the fifth field of the
    loop file's plant.security names it (DER or PEM); without it loopdoctor
    pins the certificate it sees at the first connection.

the private key (client-key.pem, mode 0600) stays with loopdoctor: never send it.
The certificate names the application URI (default urn:loopdoctor:client) that
loopdoctor announces; a server that checks it needs the same in its store.
"""


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "certificate",
        help="make the client certificate for a plant's OPC UA server",
        description="Make a self-signed OPC UA application instance certificate (RSA 2048, "
        "SHA-256, clientAuth) and its private key for loopdoctor, and print the loop "
        "file's security setting and what the server's administrator must do.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--out",
        default="loopdoctor-client",
        metavar="DIR",
        help="where the files go (default: %(default)s)",
    )
    p.add_argument(
        "--uri",
        default="urn:loopdoctor:client",
        help="the application URI in the certificate (default: %(default)s)",
    )
    p.add_argument(
        "--name",
        default="loopdoctor client",
        help="the certificate's common name (default: %(default)s)",
    )
    p.add_argument(
        "--hostname",
        action="append",
        default=[],
        metavar="HOST",
        help="a DNS name or IP address of this machine for the certificate (repeatable; "
        "the local host name is always added)",
    )
    p.add_argument(
        "--days", default="730", metavar="N", help="validity in days (default: %(default)s)"
    )
    p.add_argument(
        "--server-certificate",
        metavar="FILE",
        help="the plant server's certificate, for the printed security setting",
    )
    p.add_argument("--force", action="store_true", help="replace existing files")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from loopdoctor.plant.certs import (
        certificate_fingerprint,
        load_certificate,
        make_certificate,
    )

    try:
        days = float(args.days)
    except ValueError:
        days = math.nan
    if not (math.isfinite(days) and days == int(days) and 1 <= days <= 7300):
        raise UsageError(f"--days {args.days!r}: a whole number of days from 1 to 7300 is allowed")
    if not args.uri.startswith("urn:") or any(c.isspace() for c in args.uri):
        raise UsageError(
            f"--uri {args.uri!r}: an application URI like urn:loopdoctor:client is allowed"
        )
    out = Path(args.out)
    der, pem, key = out / "client-cert.der", out / "client-cert.pem", out / "client-key.pem"
    existing = [f for f in (der, pem, key) if f.exists()]
    if existing and not args.force:
        raise UsageError(
            f"--out {out}: {existing[0].name} exists; --force replaces it (the server then "
            "needs the new certificate)"
        )
    if args.server_certificate is not None:
        try:
            load_certificate(args.server_certificate)
        except Exception as exc:
            raise UsageError(
                f"--server-certificate {args.server_certificate!r}: not a readable DER or PEM "
                f"certificate ({exc})"
            ) from None
    try:
        make_certificate(
            der,
            key,
            common_name=args.name,
            uri=args.uri,
            role="client",
            hostnames=tuple(args.hostname),
            days=int(days),
        )
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write the certificate: {exc}") from None
    from cryptography.hazmat.primitives.serialization import Encoding

    cert = load_certificate(der)
    pem.write_bytes(cert.public_bytes(Encoding.PEM))
    server = f",{Path(args.server_certificate).absolute()}" if args.server_certificate else ""
    print(f"wrote {der} and {pem} (the certificate) and {key} (the private key, keep it here)")
    print(f"  subject: CN={args.name}; application URI: {args.uri}")
    print(f"  valid until: {cert.not_valid_after_utc:%Y-%m-%d}")
    print(f"  SHA-256 fingerprint: {certificate_fingerprint(cert)}")
    print("the plant server's administrator must trust this certificate (client-cert.der or .pem)")
    print("loop file, [plant]:")
    print(f'  security = "Basic256Sha256,SignAndEncrypt,{der.absolute()},{key.absolute()}{server}"')
    return 0
