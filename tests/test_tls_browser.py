"""``serve --tls-cert FILE --tls-key FILE`` (issue 27: a secure context on a LAN, which a
phone's DeviceOrientation needs): a throwaway self-signed certificate, the page's
server (:func:`mmteleop_app.page.start_server`, what ``serve`` starts) over https; a
verifying https client gets the page, a plain-http one does not, and Chromium (told to
accept the self-signed certificate) connects its websocket and counts the page a secure
context. Bad files are one line each, before any port is taken."""

from __future__ import annotations

import datetime
import ipaddress
import ssl
import urllib.request
from pathlib import Path
from typing import Any

import pytest
from test_app_browser import _wait_until, launch  # noqa: F401

from mmteleop.cli import main


def _self_signed(tmp_path: Path) -> tuple[Path, Path]:
    """A certificate for 127.0.0.1 valid for a day, and its key (PEM files)."""
    x509 = pytest.importorskip("cryptography.x509")
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "127.0.0.1")])
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.SubjectAlternativeName(
                [x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]), critical=False)
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .sign(key, hashes.SHA256()))
    cert_path, key_path = tmp_path / "cert.pem", tmp_path / "key.pem"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_path.write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                           serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
    return cert_path, key_path


def test_bad_tls_files_are_one_line(tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    cert, key = _self_signed(tmp_path)
    cases = [
        (["--tls-cert", str(cert)], "--tls-cert and --tls-key go together"),
        (["--tls-cert", str(tmp_path / "no.pem"), "--tls-key", str(key)], "no such file"),
        (["--tls-cert", str(key), "--tls-key", str(key)], "not a PEM certificate"),
        (["--tls-cert", str(cert), "--tls-key", str(cert)], "not a PEM certificate"),
    ]
    for argv, needle in cases:
        assert main(["serve", "--port", "1", *argv]) == 1, argv  # before the port
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0], (argv, err)


def test_the_page_over_https_is_a_secure_context(tmp_path: Path,
                                                 launch: Any) -> None:  # noqa: F811
    from mmteleop_app.page import start_server, tls_context

    cert, key = _self_signed(tmp_path)
    server = start_server("127.0.0.1", 0, "mmteleop", tls=tls_context(cert, key))
    try:
        port = server.get_port()
        verified = ssl.create_default_context(cafile=str(cert))  # checks 127.0.0.1 too
        with urllib.request.urlopen(f"https://127.0.0.1:{port}/?phone=1", context=verified,
                                    timeout=60) as page:
            assert page.status == 200 and b"<html" in page.read()
        with pytest.raises(OSError):  # plain http on that port: no page
            urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=60).read()
        context = launch().new_context(ignore_https_errors=True)
        browser_page = context.new_page()
        browser_page.goto(f"https://127.0.0.1:{port}/?phone=1", timeout=120_000)
        assert _wait_until(lambda: len(server.get_clients()) == 1)  # its wss:// connected
        assert browser_page.evaluate("window.location.protocol") == "https:"
        assert browser_page.evaluate("window.isSecureContext") is True
        assert browser_page.evaluate("typeof DeviceOrientationEvent") == "function"
    finally:
        server.stop()
