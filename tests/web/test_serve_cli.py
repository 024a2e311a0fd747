"""``loopdoctor serve`` end to end: URLs with tokens printed, loopback, Ctrl-C, bad arguments."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from loopdoctor.cli import main
from loopdoctor.store import SessionStore
from tests.web.conftest import EXAMPLES, PAPER_SETUP, bearer, wait_for

LOOP = str(EXAMPLES / "paper.toml")


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("LOOPDOCTOR_")}
    env.update(extra)
    return env


def test_serve_uses_tokens_from_the_environment_acts_and_stops_on_ctrl_c(tmp_path: Path) -> None:
    db = tmp_path / "c.db"
    op, viewer = "operator-token-0123456789", "viewer-token-0123456789"
    argv = ["serve", LOOP, "--port", "0", "--speed", "200", "--db", str(db)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "loopdoctor", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(LOOPDOCTOR_TOKEN=op, LOOPDOCTOR_VIEWER_TOKEN=viewer),
    )
    try:
        assert proc.stdout is not None
        lines = [proc.stdout.readline() for _ in range(3)]
        text = "".join(lines)
        m = re.search(r"operator and viewer: (http://127\.0\.0\.1:\d+/) \(tokens from", text)
        assert m, text
        base = m.group(1)
        # tokens the user chose are not repeated in the log
        assert op not in text and viewer not in text
        deadline = time.monotonic() + 20
        with httpx.Client(base_url=base) as c:
            while True:
                try:
                    if c.get("/").status_code == 200:
                        break
                except httpx.TransportError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.1)
            assert c.get("/api/state", headers=bearer(viewer)).json()["role"] == "viewer"
            assert c.post("/api/start", json=PAPER_SETUP, headers=bearer(op)).status_code == 202
            wait_for(c, op, lambda s: bool(s.get("can", {}).get("confirm")))
        proc.send_signal(signal.SIGINT)
        assert proc.wait(20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    # the session that ran is in the file, closed with the stop
    with SessionStore.open(db, readonly=True) as store:
        info = store.info()
        assert info.finished and info.outcome == "aborted"
        assert [a.action for a in store.actions()] == ["start"]


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--speed", "0"], "--speed"),
        (["--speed", "nan"], "--speed"),
        (["--port", "70000"], "--port"),
        (["--host", "no.such.host.invalid"], "--host"),
    ],
)
def test_serve_bad_arguments_exit_2(
    tmp_path: Path, args: list[str], words: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["serve", LOOP, "--db", str(tmp_path / "c.db"), *args])
    assert code == 2
    assert words in capsys.readouterr().err


def test_serve_refuses_an_unfinished_session_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = tmp_path / "c.db"
    store = SessionStore.create(
        db, loop_text="", loop_source=None, command="test", argv=[], meta={"sample_time": 1.0}
    )
    store.close()
    assert main(["serve", LOOP, "--db", str(db), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert "unfinished" in err and str(db) in err


def test_beyond_loopback_the_console_needs_tls_or_an_explicit_insecure_http(
    tmp_path: Path,
) -> None:
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "loopdoctor",
            "serve",
            LOOP,
            "--host",
            "0.0.0.0",
            "--port",
            "0",
            "--db",
            str(tmp_path / "c.db"),
        ],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=60,
    )
    assert done.returncode == 2
    assert "--host 0.0.0.0: beyond loopback the console needs TLS" in done.stderr
    assert not (tmp_path / "c.db").exists()
    half = subprocess.run(
        [sys.executable, "-m", "loopdoctor", "serve", LOOP, "--tls-cert", LOOP],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=60,
    )
    assert half.returncode == 2 and "--tls-key: needed together with --tls-cert" in half.stderr


def test_https_and_the_host_guard_beyond_loopback(tmp_path: Path) -> None:
    from loopdoctor.loopfile import load_loopfile
    from loopdoctor.plant.certs import make_certificate
    from loopdoctor.web.server import ConsoleServer, Exposure, make_console
    from loopdoctor.web.tokens import Tokens

    cert, key = tmp_path / "console.pem", tmp_path / "console-key.pem"
    make_certificate(
        cert,
        key,
        common_name="console",
        uri="urn:test:console",
        role="server",
        hostnames=("console.plant.example",),
    )
    tokens = Tokens.generate()
    console = make_console(load_loopfile(LOOP), tmp_path / "c.db", speed=100.0)
    exposure = Exposure(tls_cert=cert, tls_key=key, allowed_hosts=("console.plant.example",))
    srv = ConsoleServer(console, tokens, host="0.0.0.0", exposure=exposure).start()
    try:
        port = srv.url.rsplit(":", 1)[1]
        url = f"https://127.0.0.1:{port}"
        with httpx.Client(base_url=url, verify=False) as c:
            ok = c.get(
                "/api/state", headers={**bearer(tokens.viewer), "Host": "console.plant.example"}
            )
            assert ok.status_code == 200 and ok.json()["role"] == "viewer"
            assert c.get("/", headers={"Host": "evil.example"}).status_code == 400
        with pytest.raises(httpx.TransportError), httpx.Client() as plain:
            plain.get(f"http://127.0.0.1:{port}/", timeout=5)
    finally:
        srv.stop()
