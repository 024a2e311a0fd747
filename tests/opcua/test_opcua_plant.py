"""The OPC UA plant against a real asyncua server: samples, security errors, link loss."""

from __future__ import annotations

import asyncio
import logging
import math
import time
from pathlib import Path
from typing import Any

import pytest
from numpy.testing import assert_array_equal

from loopdoctor.errors import LoopFileError, PlantAuthError, PlantConnectionError
from loopdoctor.loopfile import LoopFile, SimulatedPlantConfig
from loopdoctor.plant.base import Measurement, Plant
from loopdoctor.plant.certs import make_certificate
from loopdoctor.plant.opcua import OpcUaPlant, open_opcua_plant
from loopdoctor.plant.opcua_server import BackgroundPlantServer
from loopdoctor.plant.simulated import SimulatedPlant
from tests.opcua.helpers import (
    PASSWORD,
    PASSWORD_ENV,
    client_config,
    forced_none_session,
    free_port,
)

# paper.toml: y = 14 + 0.9 · G(s) · u, noise std 0.22, stationary at u0 = 40
Y0 = 14.0 + 0.9 * 40.0


def _pi(h: float, K: float = 0.4, Ti: float = 30.0) -> tuple[float, float]:
    return K, K * h / Ti


def run_loop(
    plant: OpcUaPlant, n: int, r: float, *, hold: float | None = None
) -> list[tuple[Measurement, float, float]]:
    """A PI loop paced at the plant's wall-clock period: (measurement, u, read time)."""
    kp, ki = _pi(plant.sample_time)
    integral = 40.0
    start = time.monotonic()
    out = []
    for k in range(n):
        delay = start + k * plant.wall_period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        t0 = time.monotonic()
        m = plant.read()
        took = time.monotonic() - t0
        if hold is not None or not m.ok:
            u = hold if hold is not None else integral  # manual at the last output
        else:
            e = r - m.y
            integral = min(100.0, max(0.0, integral + ki * e))
            u = min(100.0, max(0.0, integral + kp * e))
        plant.write(u)
        plant.advance()
        out.append((m, u, took))
    return out


def server_samples(server: BackgroundPlantServer, ms: list[Measurement]) -> list[int]:
    published = server.run(lambda: dict(server.server.published))
    return [published[m.source_time] for m in ms if m.status == "good" and m.source_time]


def test_first_sample_is_the_stationary_plant(free_server: BackgroundPlantServer) -> None:
    with open_opcua_plant(client_config(free_server)) as plant:
        assert isinstance(plant, Plant)
        assert plant.link_ok and plant.link_down_since is None
        m = plant.read()
        assert m.status == "good" and m.link_ok
        assert abs(m.y - Y0) < 7 * 0.22
        assert m.valve_position == pytest.approx(40.0)
        assert m.source_time is not None and abs(m.source_time - time.time()) < 30.0
        assert m.t == 0.0
        plant.advance()
        assert plant.read().t == 1.0


def test_closed_loop_takes_each_server_sample_at_most_once(
    free_server: BackgroundPlantServer,
) -> None:
    with open_opcua_plant(client_config(free_server)) as plant:
        log = run_loop(plant, 150, r=52.0)
        last_u = log[-1][1]
        stats = plant.stats
    ms = [m for m, _, _ in log]
    assert all(m.link_ok for m in ms)
    good = [m for m in ms if m.status == "good"]
    assert len(good) >= 0.8 * len(ms)  # stale reads are marked, never good
    times = [m.source_time for m in good]
    assert times == sorted(set(times))  # strictly increasing source times
    ks = server_samples(free_server, good)
    assert len(ks) == len(set(ks))  # no server sample taken twice
    assert stats.samples == len(good)
    assert max(took for _, _, took in log) < plant.max_wait + 0.25
    # close() sent the last OP: the server holds it
    op = free_server.run(lambda: free_server.server.op)
    assert op == pytest.approx(last_u)


def test_link_loss_pauses_and_recovers(free_server: BackgroundPlantServer) -> None:
    plant = open_opcua_plant(client_config(free_server), backoff=(0.05, 0.3))
    try:
        before = run_loop(plant, 10, r=51.0)
        k_before = free_server.run(lambda: free_server.server.k)
        free_server.stop_network()
        t_stop = time.monotonic()
        down: list[Measurement] = []
        deadline = t_stop + 3.0
        while time.monotonic() < deadline and len(down) < 40:
            t0 = time.monotonic()
            m = plant.read()
            assert time.monotonic() - t0 < plant.max_wait + 0.25
            if not m.link_ok:
                assert m.status == "bad" and math.isnan(m.y) and not m.ok
                down.append(m)
            plant.write(42.0)  # the runtime holds its output; this is only remembered
            plant.advance()
            time.sleep(plant.wall_period)
        assert down, "the loss was never reported"
        since = plant.link_down_since
        assert since is not None and since - t_stop < 1.5
        time.sleep(0.5)
        free_server.start_network()
        assert plant.book.wait_up(5.0), "the link did not recover"
        restored_after = time.monotonic() - t_stop
        after = run_loop(plant, 20, r=51.0, hold=42.0)
        k_after = free_server.run(lambda: free_server.server.k)
        events = plant.drain_events()
    finally:
        plant.close()
    assert [e.kind for e in events] == ["lost", "restored"]
    assert events[0].t <= events[1].t
    assert restored_after < 5.0
    assert plant.stats.reconnects == 1
    # the plant kept running at its last OP while the client was away
    assert k_after - k_before > 0.5 * (restored_after / free_server.server.period)
    op = free_server.run(lambda: free_server.server.op)
    assert op == 42.0  # the newest command, sent once the link was back
    good = [m for m, _, _ in before + after if m.status == "good"]
    times = [m.source_time for m in good]
    assert times == sorted(set(times))
    ks = server_samples(free_server, good)
    assert len(ks) == len(set(ks))
    assert all(m.link_ok for m, _, _ in after)


def test_wrong_password(
    free_server: BackgroundPlantServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(PASSWORD_ENV, "not-the-password")
    with pytest.raises(PlantAuthError) as info:
        open_opcua_plant(client_config(free_server))
    message = str(info.value)
    assert "login as user 'engineer' rejected" in message
    assert "wrong user name or password" in message
    assert info.value.exit_code == 2


def test_untrusted_client_certificate(
    free_server: BackgroundPlantServer, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG)
    cert, key = tmp_path / "stranger.der", tmp_path / "stranger.pem"
    make_certificate(cert, key, common_name="stranger", uri="urn:stranger", role="client")
    pki = free_server.server.pki
    security = f"Basic256Sha256,SignAndEncrypt,{cert},{key},{pki.server_cert}"
    with pytest.raises(PlantAuthError) as info:
        open_opcua_plant(client_config(free_server, security=security))
    message = str(info.value)
    assert "rejected the client certificate" in message and "stranger.der" in message
    assert "BadCertificateUntrusted" in message
    assert info.value.exit_code == 2
    assert list(pki.rejected.glob("*.der")), "the server keeps the rejected certificate"
    server_side = [
        r
        for r in caplog.records
        if r.name.startswith(("asyncuagds", "loopdoctor.plant.opcua_server"))
    ]
    assert any("to trust it, move" in r.getMessage() for r in server_side)
    assert not [r for r in server_side if r.exc_info], "one line, no traceback, per rejection"


def test_not_the_trusted_server_certificate(
    free_server: BackgroundPlantServer, tmp_path: Path
) -> None:
    other = tmp_path / "other-server.der"
    make_certificate(other, tmp_path / "k.pem", common_name="x", uri="urn:x", role="server")
    pki = free_server.server.pki
    security = f"Basic256Sha256,Sign,{pki.client_cert},{pki.client_key},{other}"
    with pytest.raises(PlantAuthError, match=r"is not the trusted one in .*other-server\.der"):
        open_opcua_plant(client_config(free_server, security=security))


def test_no_security_against_a_secure_server(free_server: BackgroundPlantServer) -> None:
    with pytest.raises(PlantAuthError, match="offers no endpoint with no security; it offers: "):
        open_opcua_plant(client_config(free_server, security=None))


def test_a_forced_security_none_channel_is_refused(
    free_server: BackgroundPlantServer, caplog: pytest.LogCaptureFixture
) -> None:
    """A client that ignores the advertised endpoints cannot open a None channel.

    Without the guard asyncua accepts it: session, clear-text password, OP written.
    """
    srv = free_server.server
    before = srv.op
    with caplog.at_level(logging.WARNING, logger="loopdoctor.plant.opcua_server"):
        answer = asyncio.run(
            forced_none_session(srv.settings.endpoint, "engineer", PASSWORD, srv.node_id("OP"))
        )
    assert answer.startswith("refused at CreateSession"), answer
    assert "BadSecurityPolicyRejected" in answer
    assert srv.op == before
    assert "CreateSession over security policy None refused" in caplog.text


def test_other_policies_connect(free_server: BackgroundPlantServer) -> None:
    pki = free_server.server.pki
    security = f"Aes256Sha256RsaPss,Sign,{pki.client_cert},{pki.client_key}"
    with open_opcua_plant(client_config(free_server, security=security)) as plant:
        assert plant.read().status == "good"


def test_unreachable_endpoint(free_server: BackgroundPlantServer) -> None:
    endpoint = f"opc.tcp://127.0.0.1:{free_port()}"
    with pytest.raises(PlantConnectionError, match="cannot reach the OPC UA server"):
        open_opcua_plant(client_config(free_server, endpoint=endpoint))


def test_password_variable_not_set(
    free_server: BackgroundPlantServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(PASSWORD_ENV)
    with pytest.raises(LoopFileError, match=f"{PASSWORD_ENV} is not set") as info:
        open_opcua_plant(client_config(free_server))
    assert info.value.key == "plant.password_env"


def test_unknown_node_and_read_only_op(free_server: BackgroundPlantServer) -> None:
    with pytest.raises(LoopFileError, match="no such node") as info:
        open_opcua_plant(client_config(free_server, pv="ns=2;s=Loop9.PV"))
    assert info.value.key == "plant.pv"
    with pytest.raises(PlantAuthError, match=r"may not write the OP node ns=2;s=Loop1\.PV"):
        open_opcua_plant(client_config(free_server, op="ns=2;s=Loop1.PV"))


def test_not_a_simulated_loop_file(paper: LoopFile, pki_root: Path) -> None:
    from loopdoctor.errors import UsageError
    from loopdoctor.plant.opcua_server import PlantServer, PlantServerSettings

    with pytest.raises(UsageError, match="no password set"):
        PlantServer(paper, PlantServerSettings(pki=pki_root))
    with pytest.raises(UsageError, match="--speed"):
        PlantServer(paper, PlantServerSettings(pki=pki_root, password="x", speed=0.0))
    with pytest.raises(UsageError, match="--endpoint"):
        PlantServer(paper, PlantServerSettings(pki=pki_root, password="x", endpoint="tcp://a"))


def pi_velocity(plant: Plant, n: int, r: float, u: float) -> tuple[list[float], ...]:
    """A PI controller in velocity form, unpaced: y, u and valve position per sample."""
    K, Ti, h = 0.5, 25.0, plant.sample_time
    e_old = 0.0
    ys, us, xs = [], [], []
    for _ in range(n):
        m = plant.read()
        assert m.ok, m
        e = r - m.y
        u = min(100.0, max(0.0, u + K * (e - e_old) + K * h / Ti * e))
        e_old = e
        plant.write(u)
        plant.advance()
        ys.append(m.y)
        us.append(u)
        xs.append(m.valve_position if m.valve_position is not None else math.nan)
    return ys, us, xs


def test_lockstep_reproduces_the_simulation_sample_for_sample(
    paper: LoopFile, free_server: BackgroundPlantServer
) -> None:
    """With the server in lock-step, the samples over OPC UA are the simulator's own."""
    assert isinstance(paper.plant, SimulatedPlantConfig)
    srv = free_server.server

    def freeze() -> tuple[dict[str, Any], float]:
        srv.set_lockstep(True)
        return srv.plant.state(), srv.op

    state, op = free_server.run(freeze)
    n = 250
    try:
        config = client_config(free_server)
        with open_opcua_plant(config, max_wait=config.timeout) as remote:
            y_remote, u_remote, x_remote = pi_velocity(remote, n, r=54.0, u=op)
            stats = remote.stats
    finally:
        free_server.run(lambda: srv.set_lockstep(False))
    local = SimulatedPlant(paper.plant, paper.setup.operating_point_u)
    local.restore(state)
    y_local, u_local, x_local = pi_velocity(local, n, r=54.0, u=op)
    # a Double goes through OPC UA unchanged: the very same numbers
    assert_array_equal(y_remote, y_local)
    assert_array_equal(u_remote, u_local)
    assert_array_equal(x_remote, x_local)
    assert (stats.samples, stats.stale, stats.superseded) == (n, 0, 0)
    assert abs(sum(y_local[-30:]) / 30 - 54.0) < 1.0  # and the PI loop reached its setpoint


def test_a_restarted_server_does_not_deliver_its_last_sample_again(
    free_server: BackgroundPlantServer,
) -> None:
    """The server republishes its current sample with that sample's own source time."""
    srv = free_server.server
    free_server.run(lambda: srv.set_lockstep(True))
    try:
        config = client_config(free_server)
        with open_opcua_plant(config, max_wait=config.timeout, backoff=(0.05, 0.2)) as plant:
            first = plant.read()
            k_first = free_server.run(lambda: srv.k)
            free_server.stop_network()
            free_server.start_network()  # republishes sample k_first
            deadline = time.monotonic() + 5.0
            while plant.book.connected is False and time.monotonic() < deadline:
                time.sleep(0.01)
            assert plant.book.connected
            time.sleep(0.2)
            assert not plant.link_ok  # connected, but the only sample there is the old one
            m = plant.read()
            assert not m.link_ok
            plant.write(41.0)  # in lock-step, the OP moves the plant on
            assert plant.book.wait_up(5.0)
            second = plant.read()
    finally:
        free_server.run(lambda: srv.set_lockstep(False))
    assert first.source_time is not None and second.source_time is not None
    assert second.source_time > first.source_time
    ks = server_samples(free_server, [first, second])
    assert ks == [k_first, k_first + 1]
    assert plant.stats.dropped >= 1


def _client_loopfile(
    path: Path, server: BackgroundPlantServer, paper: LoopFile, **plant: Any
) -> Path:
    """A loop file with the paper's [setup] whose [plant] reaches ``server``."""
    config = client_config(server, **plant)
    lines = ["[plant]", 'type = "opcua"']
    for key in ("endpoint", "pv", "op", "valve_position", "security", "username", "password_env"):
        value = getattr(config, key)
        if value is not None:
            lines.append(f'{key} = "{value}"')
    lines += [f"sample_time = {config.sample_time}", f"speed = {config.speed}", "[setup]"]
    s = paper.setup
    for key in (
        "operating_point_u",
        "allowed_deviation_y",
        "allowed_deviation_u",
        "estimated_gain",
        "estimated_delay",
        "estimated_time_constant",
    ):
        lines.append(f"{key} = {getattr(s, key)}")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("fault", ["password", "certificate"])
def test_commission_refused_exits_2_with_a_clear_message(
    fault: str,
    free_server: BackgroundPlantServer,
    paper: LoopFile,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from loopdoctor import cli

    changes: dict[str, Any] = {}
    if fault == "password":
        monkeypatch.setenv(PASSWORD_ENV, "wrong")
        expected = "login as user 'engineer' rejected (BadUserAccessDenied)"
    else:
        cert, key = tmp_path / "stranger.der", tmp_path / "stranger.pem"
        make_certificate(cert, key, common_name="stranger", uri="urn:stranger", role="client")
        changes["security"] = f"Basic256Sha256,SignAndEncrypt,{cert},{key}"
        expected = "rejected the client certificate"
    loop = _client_loopfile(tmp_path / "loop.toml", free_server, paper, **changes)
    rc = cli.main(["commission", str(loop), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert expected in err
    assert err.startswith("loopdoctor commission: error: ")
    assert len(err.strip().splitlines()) == 1  # one clear line, no traceback


def test_a_write_request_gives_each_node_its_own_status(
    free_server: BackgroundPlantServer,
) -> None:
    """A NaN for OP is refused (BadOutOfRange) without failing the other node of the request;
    a written OP carries a source time."""
    from asyncua import Client, ua

    srv = free_server.server
    pki = srv.pki

    async def main() -> tuple[list[str], Any, float]:
        client = Client(srv.settings.endpoint, timeout=4)
        await client.set_security_string(
            f"Basic256Sha256,SignAndEncrypt,{pki.client_cert},{pki.client_key},{pki.server_cert}"
        )
        client.application_uri = "urn:loopdoctor:client"
        client.set_user("engineer")
        client.set_password(PASSWORD)
        async with client:
            op, sample = client.get_node(srv.node_id("OP")), client.get_node(srv.node_id("Sample"))
            params = ua.WriteParameters()
            for node, value in (
                (op, ua.Variant(math.nan, ua.VariantType.Double)),
                (sample, ua.Variant(3, ua.VariantType.Int64)),
            ):
                item = ua.WriteValue()
                item.NodeId, item.AttributeId = node.nodeid, ua.AttributeIds.Value
                item.Value = ua.DataValue(value)
                params.NodesToWrite.append(item)
            statuses = [r.name for r in await client.uaclient.write(params)]
            await op.write_value(ua.DataValue(ua.Variant(41.0, ua.VariantType.Double)))
            dv = await op.read_data_value()
            return statuses, dv.SourceTimestamp, dv.Value.Value

    statuses, source_time, value = asyncio.run(main())
    assert statuses == ["BadOutOfRange", "BadUserAccessDenied"]
    assert value == 41.0
    assert source_time is not None
    assert abs(source_time.timestamp() - time.time()) < 30
