"""Interoperability with an independent OPC UA stack: node-opcua against our plant-server.

node-opcua (``tests/interop/``, installed by ``.ci/run`` with npm) is a client
that shares no code with asyncua. It connects with its own certificate (trusted
by the plant-server's PKI like any client's), logs in, browses the loop's folder,
reads PV with its status and source time, writes OP and is refused a string for
it; with security mode None it does not get a session. Skipped where node or the
npm packages are missing, unless ``LOOPDOCTOR_REQUIRE_NODE`` is set (CI).
"""

from __future__ import annotations

import datetime
import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
from cryptography.hazmat.primitives.serialization import Encoding

from loopdoctor.loopfile import LoopFile
from loopdoctor.plant.certs import load_certificate, make_certificate
from loopdoctor.plant.opcua_server import BackgroundPlantServer
from tests.opcua.helpers import PASSWORD, start_server

INTEROP = Path(__file__).parents[1] / "interop"
NODE = shutil.which("node")
URI = "urn:loopdoctor:interop:node-opcua"

if NODE is None or not (INTEROP / "node_modules" / "node-opcua").is_dir():
    if os.environ.get("LOOPDOCTOR_REQUIRE_NODE"):
        raise RuntimeError(
            "LOOPDOCTOR_REQUIRE_NODE is set but node or tests/interop/node_modules is missing "
            "(.ci/run installs them: apt-get install nodejs npm; npm ci in tests/interop)"
        )
    pytest.skip("node-opcua is not installed (npm ci in tests/interop)", allow_module_level=True)


@pytest.fixture(scope="module")
def server(paper: LoopFile, tmp_path_factory: pytest.TempPathFactory) -> Any:
    root = tmp_path_factory.mktemp("interop")
    with start_server(paper, root / "pki", speed=20.0) as srv:
        yield srv, root


def _node_client(srv: BackgroundPlantServer, root: Path, mode: str, write_op: float) -> Any:
    der, key, pem = root / "node.der", root / "node-key.pem", root / "node.pem"
    if not der.exists():
        make_certificate(der, key, common_name="node-opcua interop", uri=URI, role="client")
        pem.write_bytes(load_certificate(der).public_bytes(Encoding.PEM))
        shutil.copyfile(der, srv.server.pki.trusted / "node-opcua.der")
    s = srv.server
    config = {
        "endpoint": s.settings.endpoint,
        "pki": str(root / "node-pki"),
        "application_uri": URI,
        "cert": str(pem),
        "key": str(key),
        "user": s.settings.username,
        "password": PASSWORD,
        "folder": f"ns=2;s={s.settings.prefix}",
        "pv": s.node_id("PV"),
        "op": s.node_id("OP"),
        "write_op": write_op,
        "mode": mode,
    }
    path = root / f"{mode}.json"
    path.write_text(json.dumps(config))
    assert NODE is not None
    done = subprocess.run(
        [NODE, str(INTEROP / "client.js"), str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=INTEROP,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_node_opcua_client_reads_and_writes_over_a_secure_channel(server: Any) -> None:
    srv, root = server
    answer = _node_client(srv, root, "secure", 47.5)
    assert answer["stage"] == "done", answer
    assert answer["browse"] == ["Installed", "OP", "PV", "Sample", "ValvePosition"]
    assert answer["pv"]["type"] == "Double" and answer["pv"]["status"] == "Good"
    assert isinstance(answer["pv"]["value"], float)
    stamp = datetime.datetime.fromisoformat(answer["pv"]["source_time"].replace("Z", "+00:00"))
    assert abs((datetime.datetime.now(datetime.UTC) - stamp).total_seconds()) < 60
    assert answer["write"] == "Good" and answer["op"] == 47.5
    assert answer["write_string"] == "BadTypeMismatch"
    assert srv.server.op == 47.5


def test_node_opcua_gets_no_session_with_security_none(server: Any) -> None:
    srv, root = server
    before = srv.server.op
    answer = _node_client(srv, root, "none", 12.5)
    assert answer["stage"] == "session" and "error" in answer, answer
    assert srv.server.op == before
