"""TLS for the service's links: a local certificate authority and the router's certificate.

Zenoh's ``tls/HOST:PORT`` endpoints encrypt every link; clients verify the router's certificate
against ``tls.ca`` (and its name against the endpoint's host), and the user/password
authentication runs inside the encrypted link. :func:`make_certificates` writes what a small fleet
needs (``vista deploy certs --out DIR``): ``ca.pem`` (give it to every node), ``router.pem`` and
``router.key`` (the host's only; mode 0600). Keys are ECDSA P-256; the router certificate names
``localhost``, ``127.0.0.1`` and the given host names or addresses. Both carry the key identifiers
and usages RFC 5280 asks for, which strict verifiers (Python >= 3.13's default
``VERIFY_X509_STRICT``) require.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from pathlib import Path


def make_certificates(out: str | Path, names: list[str] | None = None, days: int = 365,
                      valid_from: datetime.datetime | None = None) -> dict[str, Path]:
    """A new CA and a router certificate signed by it in ``out``, valid from ``valid_from`` (default
    five minutes ago) for ``days``; returns {"ca", "cert", "key"}."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    start = valid_from or datetime.datetime.now(datetime.timezone.utc) - datetime.timedelta(minutes=5)
    valid = dict(not_valid_before=start, not_valid_after=start + datetime.timedelta(days=days))

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "VISTA deployment CA")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(valid["not_valid_before"])
          .not_valid_after(valid["not_valid_after"])
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
                                       key_encipherment=False, data_encipherment=False, key_agreement=False,
                                       encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))

    key = ec.generate_private_key(ec.SECP256R1())
    alt: list[x509.GeneralName] = []
    for n in ["localhost", "127.0.0.1", *(names or [])]:
        try:
            alt.append(x509.IPAddress(ipaddress.ip_address(n)))
        except ValueError:
            alt.append(x509.DNSName(n))
    cert = (x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "vista router")]))
            .issuer_name(ca_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(valid["not_valid_before"]).not_valid_after(valid["not_valid_after"])
            .add_extension(x509.SubjectAlternativeName(alt), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .add_extension(x509.KeyUsage(digital_signature=True, key_agreement=False, key_cert_sign=False, crl_sign=False,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([x509.oid.ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
            .sign(ca_key, hashes.SHA256()))

    pem = serialization.Encoding.PEM
    paths = {"ca": out / "ca.pem", "cert": out / "router.pem", "key": out / "router.key"}
    paths["ca"].write_bytes(ca.public_bytes(pem))
    paths["cert"].write_bytes(cert.public_bytes(pem))
    fd = os.open(paths["key"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()))
    return paths


def check_router_tls(cert: str | Path, key: str | Path, ca: str | Path, now: datetime.datetime | None = None) -> None:
    """Refuse, with the reason, a router certificate that is expired or not yet valid (its dates
    named), that does not match its private key or was not signed by ``ca``, or a private key that
    group or others may read. Raises ``ValueError``."""
    from cryptography import x509
    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec, padding, rsa

    from vista_core.deploy.config import check_private_file

    cert, key, ca = Path(cert), Path(key), Path(ca)
    for p, what in ((cert, "tls.cert"), (key, "tls.key"), (ca, "tls.ca")):
        if not p.is_file():
            raise ValueError(f"{what} {p} does not exist")
    check_private_file(key, "tls.key")
    try:
        c = x509.load_pem_x509_certificate(cert.read_bytes())
        authority = x509.load_pem_x509_certificate(ca.read_bytes())
    except ValueError as exc:
        raise ValueError(f"tls: {cert} or {ca} is not a PEM certificate ({exc})") from None
    try:
        k = serialization.load_pem_private_key(key.read_bytes(), password=None)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"tls.key {key} is not an unencrypted PEM private key ({exc})") from None
    now = now or datetime.datetime.now(datetime.timezone.utc)
    for crt, p in ((c, cert), (authority, ca)):
        start, end = crt.not_valid_before_utc, crt.not_valid_after_utc
        if now > end:
            raise ValueError(f"the certificate {p} expired on {end:%Y-%m-%d %H:%M} UTC (valid {start:%Y-%m-%d} to {end:%Y-%m-%d}; "
                             "make new ones: `vista deploy certs --out DIR`)")
        if now < start:
            raise ValueError(f"the certificate {p} is not valid before {start:%Y-%m-%d %H:%M} UTC (is this clock right?)")
    pub = serialization.PublicFormat.SubjectPublicKeyInfo
    enc = serialization.Encoding.DER
    if c.public_key().public_bytes(enc, pub) != k.public_key().public_bytes(enc, pub):
        raise ValueError(f"tls.cert {cert} does not belong to tls.key {key} (their public keys differ)")
    issuer_key = authority.public_key()
    try:
        if isinstance(issuer_key, ec.EllipticCurvePublicKey):
            issuer_key.verify(c.signature, c.tbs_certificate_bytes, ec.ECDSA(c.signature_hash_algorithm))
        elif isinstance(issuer_key, rsa.RSAPublicKey):
            issuer_key.verify(c.signature, c.tbs_certificate_bytes, padding.PKCS1v15(), c.signature_hash_algorithm)
        else:
            c.verify_directly_issued_by(authority)
    except (InvalidSignature, ValueError, TypeError):
        raise ValueError(f"tls.cert {cert} was not signed by tls.ca {ca}: clients would refuse the router") from None
