"""SIGTERM ends a command as Ctrl-C does: the plant's output sent, the session resumable."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

from loopdoctor.store import SessionStore

EXAMPLES = Path(__file__).resolve().parents[2] / "loopdoctor" / "examples"


def test_sigterm_mid_commission_ends_it_cleanly_and_resumably(tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "loopdoctor",
            "commission",
            str(EXAMPLES / "paper.toml"),
            "--out",
            str(out),
            "--no-report",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    deadline = time.monotonic() + 120
    for line in proc.stdout:
        if "starts" in line:  # the first experiment runs
            break
        assert time.monotonic() < deadline
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "loopdoctor commission: terminated (SIGTERM)" in err
    assert "Traceback" not in err
    with SessionStore.open(out / "session.db", readonly=True, check=False) as store:
        info = store.info()
    assert not info.finished and info.samples > 0
