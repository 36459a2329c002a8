"""One socket write per response: the coalescing transport, and a real uvicorn server with it."""

from __future__ import annotations

import asyncio
import json
import socket
import threading
import time

import httpx
import pytest
import uvicorn

from service.http_protocol import CoalescingTransport, coalescing_protocol

HEAD = b"HTTP/1.1 200 OK\r\ncontent-length: 2\r\n\r\n"


class _Recorder:
    def __init__(self) -> None:
        self.writes: list[bytes] = []
        self.closed = False

    def write(self, data: bytes) -> None:
        assert not self.closed, "write after close"
        self.writes.append(bytes(data))

    def close(self) -> None:
        self.closed = True

    def is_closing(self) -> bool:
        return self.closed

    def get_extra_info(self, name, default=None):
        return ("127.0.0.1", 1) if name == "peername" else default


def _run(steps):
    """Runs ``steps(transport)`` on a fresh loop, then lets the loop run two more iterations;
    returns the recorder."""
    recorder = _Recorder()

    async def main():
        t = CoalescingTransport(recorder, asyncio.get_running_loop())
        await steps(t, recorder)
        await asyncio.sleep(0)
        await asyncio.sleep(0)

    asyncio.run(main())
    return recorder


def test_head_and_body_written_in_the_same_iteration_go_out_as_one_write():
    async def steps(t, rec):
        t.write(HEAD)
        assert rec.writes == []  # held
        t.write(b"{}")
        assert rec.writes == [HEAD + b"{}"]

    assert _run(steps).writes == [HEAD + b"{}"]


def test_a_head_alone_goes_out_in_the_next_iteration():
    async def steps(t, rec):
        t.write(b"HTTP/1.1 100 Continue\r\n\r\n")
        assert rec.writes == []
        await asyncio.sleep(0)  # the loop's next iteration runs the flush
        assert rec.writes == [b"HTTP/1.1 100 Continue\r\n\r\n"]
        t.write(HEAD)
        t.write(b"ok")

    assert _run(steps).writes == [b"HTTP/1.1 100 Continue\r\n\r\n", HEAD + b"ok"]


def test_order_is_kept_and_close_sends_a_held_head_first():
    async def steps(t, rec):
        t.write(b"body part that is not a head")
        t.write(HEAD)
        t.write(b"ab")
        t.write(b"HTTP/1.1 204 No Content\r\n\r\n")
        t.close()
        assert rec.closed and t.is_closing()

    rec = _run(steps)
    assert b"".join(rec.writes) == (b"body part that is not a head" + HEAD + b"ab"
                                    + b"HTTP/1.1 204 No Content\r\n\r\n")
    assert rec.writes[-1] == b"HTTP/1.1 204 No Content\r\n\r\n"  # flushed by close, before it
    assert rec.closed


def test_other_transport_methods_are_the_wrapped_ones():
    async def steps(t, rec):
        assert t.get_extra_info("peername") == ("127.0.0.1", 1)
        assert t.is_closing() is False

    _run(steps)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def coalescing_server(make_settings):
    from service.app import create_app

    port = _free_port()
    config = uvicorn.Config(create_app(make_settings(port=port)), host="127.0.0.1", port=port,
                            log_level="warning", http=coalescing_protocol())
    assert config.http.__name__ == "CoalescingHttpProtocol"
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    base = f"http://127.0.0.1:{port}"
    deadline = time.time() + 60
    while time.time() < deadline:
        try:
            if httpx.get(base + "/health/ready", timeout=2).status_code == 200:
                break
        except httpx.HTTPError:
            pass
        time.sleep(0.05)
    else:
        raise AssertionError("uvicorn did not become ready")
    yield port
    server.should_exit = True
    thread.join(10)


def _read_response(sock: socket.socket) -> tuple[bytes, bytes]:
    """Returns (head, body) of one HTTP response with a content-length."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        assert chunk, f"connection closed after {data!r}"
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    length = next(int(line.split(b":")[1]) for line in head.split(b"\r\n")
                  if line.lower().startswith(b"content-length:"))
    while len(body) < length:
        chunk = sock.recv(65536)
        assert chunk
        body += chunk
    return head, body


def test_real_server_answers_keep_alive_requests_head_and_100_continue(coalescing_server, cad_db, db_ids, helpers):
    port = coalescing_server
    vox = helpers.cad_voxels(cad_db, db_ids[2])
    payload = json.dumps({"objects": [helpers.packed_object(vox.occupancy, vox.scale)], "top_k": 3}).encode()
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as http:
        for _ in range(3):  # one kept-alive connection, answers complete and in order
            r = http.post("/retrieve", content=payload, headers={"content-type": "application/json"})
            assert r.status_code == 200 and r.json()["results"][0]["matches"][0]["cad_id"] == db_ids[2]
            assert http.get("/health/live").status_code == 200
        head = http.head("/health/live")  # a head without a body, sent in the next iteration
        assert head.status_code == 405 and head.content == b""
        assert http.post("/retrieve", content=b"{").status_code == 422
    with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
        sock.sendall(b"POST /retrieve HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                     b"Expect: 100-continue\r\nContent-Length: %d\r\n\r\n" % len(payload))
        got = b""
        while b"\r\n\r\n" not in got:
            got += sock.recv(4096)
        assert got == b"HTTP/1.1 100 Continue\r\n\r\n"  # the held interim head went out alone
        sock.sendall(payload)
        head, body = _read_response(sock)
        assert head.startswith(b"HTTP/1.1 200") and json.loads(body)["results"][0]["matches"][0]["cad_id"] == db_ids[2]
