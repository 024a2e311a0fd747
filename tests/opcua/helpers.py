"""Helpers of the OPC UA tests: free loopback ports, servers, client settings."""

from __future__ import annotations

import dataclasses
import socket
from pathlib import Path
from typing import Any

import loopdoctor
from loopdoctor.loopfile import LoopFile, OpcUaPlantConfig
from loopdoctor.plant.opcua_server import BackgroundPlantServer, PlantServerSettings

EXAMPLES = Path(loopdoctor.__file__).parent / "examples"
PASSWORD = "s3cret-for-tests"
PASSWORD_ENV = "LOOPDOCTOR_TEST_OPCUA_PASSWORD"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def start_server(loop: LoopFile, pki: Path, **settings: Any) -> BackgroundPlantServer:
    """A plant-server on a free loopback port, in a thread."""
    options: dict[str, Any] = {
        "password": PASSWORD,
        "pki": pki,
        "endpoint": f"opc.tcp://127.0.0.1:{free_port()}",
    }
    options.update(settings)
    return BackgroundPlantServer(loop, PlantServerSettings(**options))


def client_config(server: BackgroundPlantServer, **changes: Any) -> OpcUaPlantConfig:
    """The loop file's [plant] a client uses to reach ``server``."""
    srv = server.server
    config = OpcUaPlantConfig(
        endpoint=srv.settings.endpoint,
        sample_time=srv.h,
        pv=srv.node_id("PV"),
        op=srv.node_id("OP"),
        valve_position=srv.node_id("ValvePosition"),
        security=srv.pki.security_string(),
        username=srv.settings.username,
        password_env=PASSWORD_ENV,
        speed=srv.settings.speed,
        timeout=4.0,
    )
    return dataclasses.replace(config, **changes)


async def forced_none_session(endpoint: str, username: str, password: str, op_node: str) -> str:
    """A client that ignores the advertised endpoints and forces security policy None.

    It opens a secure channel with policy None, creates and activates a session
    with its password in clear text and writes 55.0 to ``op_node``. Returns
    ``"refused at <stage>: <error>"`` or ``"accepted"``.
    """
    from asyncua import Client, ua

    client = Client(endpoint, timeout=4)
    await client.connect_socket()
    stage = "hello"
    try:
        await client.send_hello()
        stage = "OpenSecureChannel"
        await client.open_secure_channel()
        stage = "CreateSession"
        params = ua.CreateSessionParameters()
        params.ClientNonce = bytes(32)
        params.ClientDescription = ua.ApplicationDescription(
            ApplicationUri="urn:forced-none", ApplicationType=ua.ApplicationType.Client
        )
        params.EndpointUrl = endpoint
        params.SessionName = "forced-none"
        params.RequestedSessionTimeout = 60_000
        created = await client.uaclient.create_session(params)
        stage = "ActivateSession"
        token = ua.UserNameIdentityToken()
        token.UserName = username
        token.Password = password.encode()
        token.EncryptionAlgorithm = None
        token.PolicyId = created.ServerEndpoints[0].UserIdentityTokens[0].PolicyId
        await client.uaclient.activate_session(
            ua.ActivateSessionParameters(UserIdentityToken=token)
        )
        stage = "Write"
        node = client.get_node(op_node)
        await node.write_value(ua.DataValue(ua.Variant(55.0, ua.VariantType.Double)))
    except Exception as exc:  # the refusal is the answer
        return f"refused at {stage}: {type(exc).__name__}: {exc}"
    finally:
        client.disconnect_socket()
    return "accepted"
