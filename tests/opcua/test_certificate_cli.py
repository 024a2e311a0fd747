"""``loopdoctor certificate``: a client certificate a plant's server can trust, and the PKI home."""

from __future__ import annotations

import shutil
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID

from loopdoctor import cli
from loopdoctor.plant.certs import (
    application_uri,
    certificate_fingerprint,
    default_pki_dir,
    load_certificate,
)
from loopdoctor.plant.opcua import open_opcua_plant
from loopdoctor.plant.opcua_server import BackgroundPlantServer
from tests.opcua.helpers import client_config


def test_certificate_is_a_client_certificate_the_plant_server_accepts_once_trusted(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], free_server: BackgroundPlantServer
) -> None:
    out = tmp_path / "client"
    assert cli.main(["certificate", "--out", str(out), "--uri", "urn:site:loopdoctor"]) == 0
    printed = capsys.readouterr().out
    der, pem, key = out / "client-cert.der", out / "client-cert.pem", out / "client-key.pem"
    cert = load_certificate(der)
    assert load_certificate(pem) == cert
    assert application_uri(cert) == "urn:site:loopdoctor"
    usage = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert ExtendedKeyUsageOID.CLIENT_AUTH in usage
    assert stat.S_IMODE(key.stat().st_mode) == 0o600
    assert certificate_fingerprint(cert) in printed
    assert "administrator must trust this certificate" in printed
    security = f"Basic256Sha256,SignAndEncrypt,{der.absolute()},{key.absolute()}"
    assert f'security = "{security}"' in printed
    pki = free_server.server.pki
    full = f"{security},{pki.server_cert}"
    with pytest.raises(Exception, match="rejected the client certificate"):
        open_opcua_plant(client_config(free_server, security=full))
    shutil.copyfile(der, pki.trusted / "site-client.der")
    with open_opcua_plant(client_config(free_server, security=full)) as plant:
        assert plant.read().link_ok


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--days", "0"], "--days '0': a whole number of days from 1 to 7300"),
        (["--days", "1.5"], "--days '1.5'"),
        (["--uri", "not a uri"], "--uri 'not a uri': an application URI"),
        (["--server-certificate", "missing.der"], "--server-certificate 'missing.der'"),
    ],
)
def test_bad_input_exits_2_with_the_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    assert cli.main(["certificate", "--out", str(tmp_path / "c"), *args]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "c" / "client-key.pem").exists()


def test_existing_files_are_kept_unless_forced(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "c"
    assert cli.main(["certificate", "--out", str(out)]) == 0
    first = (out / "client-cert.der").read_bytes()
    assert cli.main(["certificate", "--out", str(out)]) == 2
    assert "client-cert.der exists; --force replaces it" in capsys.readouterr().err
    assert (out / "client-cert.der").read_bytes() == first
    assert cli.main(["certificate", "--out", str(out), "--force"]) == 0
    assert (out / "client-cert.der").read_bytes() != first


def test_the_plant_servers_pki_lives_in_the_users_state_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    assert default_pki_dir() == tmp_path / "state" / "loopdoctor" / "pki"
    monkeypatch.delenv("XDG_STATE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_pki_dir() == tmp_path / "home" / ".local" / "state" / "loopdoctor" / "pki"
