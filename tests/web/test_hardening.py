"""The console against a browser of another site, idle sockets, report floods and echoes."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Callable

import httpx
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from loopdoctor.web.app import MAX_PENDING_SOCKETS
from loopdoctor.web.server import ConsoleServer
from tests.web.conftest import PAPER_SETUP, bearer, wait_for


def _refusal(exc: BaseException) -> int | None:
    if isinstance(exc, ConnectionClosed) and exc.rcvd is not None:
        return exc.rcvd.code
    if isinstance(exc, InvalidStatus):
        return exc.response.status_code
    return None


def test_a_websocket_from_another_sites_page_is_refused(
    serve: Callable[..., ConsoleServer],
) -> None:
    srv = serve()
    with (
        pytest.raises((ConnectionClosed, InvalidStatus)) as info,
        connect(srv.ws_url, origin="http://evil.example") as ws,  # type: ignore[arg-type]
    ):
        ws.recv(timeout=10)
    assert _refusal(info.value) in (4403, 403), info.value
    # the console's own page is welcome
    host = srv.url.removeprefix("http://")
    with connect(srv.ws_url, origin=f"http://{host}") as ws:  # type: ignore[arg-type]
        ws.send(json.dumps({"token": srv.tokens.viewer}))
        assert ws.recv(timeout=10)


def test_sockets_that_show_no_token_are_bounded(serve: Callable[..., ConsoleServer]) -> None:
    srv = serve()
    idle = [connect(srv.ws_url) for _ in range(MAX_PENDING_SOCKETS)]
    try:
        with pytest.raises((ConnectionClosed, InvalidStatus)) as info, connect(srv.ws_url) as ws:
            ws.recv(timeout=10)
        assert _refusal(info.value) in (4429, 403), info.value
    finally:
        for ws in idle:
            ws.close()


def test_a_422_names_the_field_and_value_but_never_echoes_the_request(
    serve: Callable[..., ConsoleServer],
) -> None:
    srv = serve()
    marker = "<script>" + "x" * 200 + "</script>"
    body = {**PAPER_SETUP, "allowed_deviation_y": "ten", "comment": marker}
    with httpx.Client(base_url=srv.url) as c:
        r = c.post("/api/start", json=body, headers=bearer(srv.tokens.operator))
    assert r.status_code == 422
    assert marker not in r.text and "x" * 50 not in r.text
    detail = r.json()["detail"]
    assert any(d["loc"] == ["body", "allowed_deviation_y"] for d in detail), detail
    assert any(d.get("input") == "ten" for d in detail), detail


def test_report_builds_one_at_a_time(serve: Callable[..., ConsoleServer]) -> None:
    srv = serve(speed=500.0)
    op = srv.tokens.operator
    with httpx.Client(base_url=srv.url, timeout=60) as c:
        assert c.post("/api/start", json=PAPER_SETUP, headers=bearer(op)).status_code == 202
        wait_for(c, op, lambda s: bool(s.get("can", {}).get("confirm")))
        assert c.post("/api/actions/abort", headers=bearer(op)).status_code == 202
        wait_for(c, op, lambda s: s.get("phase") in ("holding", "finished"))

    async def flood() -> list[int]:
        async with httpx.AsyncClient(base_url=srv.url, timeout=120) as ac:
            answers = await asyncio.gather(
                *(ac.post("/api/report", headers=bearer(srv.tokens.viewer)) for _ in range(6))
            )
        return sorted(a.status_code for a in answers)

    codes = asyncio.run(flood())
    assert codes.count(200) >= 1 and set(codes) <= {200, 409}, codes
    assert codes.count(409) >= 1, "six builds at once were all queued"
