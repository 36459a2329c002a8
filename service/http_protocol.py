"""uvicorn's HTTP protocol with one socket write per response.

uvicorn writes a response's status line and headers as soon as the app sends
``http.response.start``, and the body in a second write when ``http.response.body`` comes:
two ``send()`` calls and two TCP segments per answer. ``CoalescingHttpProtocol`` (uvicorn's
httptools protocol, passed as ``uvicorn.Config(http=...)``) holds the head until the next
write and sends both in one. A head that no write follows in the same event-loop iteration
(a streamed or empty-bodied answer, HEAD, 100 Continue) goes out at the start of the next
one: bytes are only ever delayed by one iteration, never reordered or dropped.

Measured on this project's 2-core VM: one ``write`` per request instead of two (strace -c);
the CPU it saves is within the host's noise (wrk, 2 processes, 1 object per request, 11
alternating pairs: median 1.03x objects/s, range 0.76-1.18x; the stub-encoder server's CPU per
request, 4 pairs: medians 214 -> 205 us); docs/benchmarks/service.md, seventh session. On a
real network it also halves the packets of each answer.
"""

from __future__ import annotations

import asyncio

_HEAD_START = b"HTTP/"
_HEAD_END = b"\r\n\r\n"


class CoalescingTransport:
    """Wraps a transport: a write that is a whole response head (``HTTP/...\\r\\n\\r\\n``) is
    held and sent with the next write, or by itself in the loop's next iteration; everything
    else is the wrapped transport's."""

    __slots__ = ("_transport", "_held", "_loop")

    def __init__(self, transport: asyncio.Transport, loop: asyncio.AbstractEventLoop) -> None:
        self._transport = transport
        self._held: bytes | None = None
        self._loop = loop

    def write(self, data: bytes) -> None:
        held = self._held
        if held is not None:
            self._held = None
            self._transport.write(held + data)
        elif data[:5] == _HEAD_START and data[-4:] == _HEAD_END:
            self._held = bytes(data)
            self._loop.call_soon(self.flush)
        else:
            self._transport.write(data)

    def flush(self) -> None:
        """Sends a held head now (nothing when none is held)."""
        held = self._held
        if held is not None:
            self._held = None
            self._transport.write(held)

    def close(self) -> None:
        self.flush()
        self._transport.close()

    def is_closing(self) -> bool:
        return self._transport.is_closing()

    def __getattr__(self, name: str):
        return getattr(self._transport, name)


def coalescing_protocol():
    """Returns the protocol class for ``uvicorn.Config(http=...)``, or "auto" (uvicorn's own
    choice) when httptools is not installed."""
    try:
        from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol
    except ImportError:  # pragma: no cover - httptools is a service dependency
        return "auto"

    class CoalescingHttpProtocol(HttpToolsProtocol):
        """uvicorn's httptools protocol writing each response head with its body."""

        def connection_made(self, transport) -> None:  # type: ignore[override]
            super().connection_made(CoalescingTransport(transport, asyncio.get_running_loop()))

    return CoalescingHttpProtocol
