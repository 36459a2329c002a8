"""Read deadlines against slow clients (slowloris): headers in the HTTP protocol, bodies in the app.

uvicorn times out only idle keep-alive connections; a connection that sends nothing, or part
of its headers, or part of its body, is otherwise held open for ever. Two deadlines close them:

- **headers** (``CADRET_HEADER_TIMEOUT_S``): ``deadline_protocol`` subclasses uvicorn's HTTP
  protocol (the ``http`` class its ``Config`` takes) with a timer armed when a connection opens
  and after each response; a connection that has not started its next request's ASGI cycle
  when it fires (silent, or headers incomplete) is closed. No answer is sent: the request
  never started. The same class keeps a connection open through the server's shutdown until
  its first request is answered: uvicorn would close it unread, losing a request sent in time.
- **bodies** (``CADRET_BODY_TIMEOUT_S``): ``DeadlineMiddleware`` bounds the time from the
  start of a request to its last body byte. Past it the request gets a 408 ``body_timeout``
  in the service's error shape with ``Connection: close``, whatever the route was doing.
- **the shutdown grace** (``CADRET_SHUTDOWN_GRACE_S``, service/supervisor.py): a request still
  running when it ends is cancelled by uvicorn; ``DeadlineMiddleware`` answers it a 503
  ``shutting_down`` (retry elsewhere) instead of uvicorn's plain-text 500.
"""

from __future__ import annotations

import asyncio
import time

from service.errors import RequestTimeoutError, ShuttingDownError, service_error_response


class DeadlineMiddleware:
    """Pure ASGI middleware answering 408 to a request whose body is not in within ``seconds``,
    and 503 to one cancelled by the server's shutdown grace."""

    def __init__(self, app, seconds: float) -> None:
        self.app = app
        self.seconds = seconds

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        deadline = time.monotonic() + self.seconds
        body_done = False
        timed_out = False

        async def timed_receive():
            nonlocal body_done, timed_out
            if body_done:  # after the body only a disconnect can come: no deadline then
                return await receive()
            try:
                async with asyncio.timeout(max(0.0, deadline - time.monotonic())):
                    message = await receive()
            except TimeoutError:
                timed_out = True
                raise _BodyTimeout from None
            if message["type"] != "http.request" or not message.get("more_body", False):
                body_done = True
            return message

        started = False
        replaced = False

        async def guarded_send(message) -> None:
            nonlocal started
            if timed_out:  # the app reacted to the cut body (an error page): ours goes instead
                if not started:
                    await reject()
                return
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        async def reject() -> None:
            nonlocal started, replaced
            if replaced:
                return
            replaced = started = True
            response = service_error_response(RequestTimeoutError(
                f"request body not received within CADRET_BODY_TIMEOUT_S = {self.seconds:g} s"))
            response.headers["connection"] = "close"  # the rest of the body may still come
            await response(scope, receive, send)

        try:
            await self.app(scope, timed_receive, guarded_send)
        except asyncio.CancelledError:
            if not started:  # the shutdown grace is over: say so, then let the task end
                started = True
                await service_error_response(ShuttingDownError(
                    "the server process stopped before answering (CADRET_SHUTDOWN_GRACE_S); retry"))(
                    scope, receive, send)
            raise
        except Exception:
            if not timed_out:
                raise
        if timed_out and not started:
            await reject()


class _BodyTimeout(Exception):
    """Raised into the app by ``receive`` once the body deadline has passed."""


def _base_protocol():
    """Returns the HTTP protocol class uvicorn's ``http="auto"`` would pick here."""
    try:
        from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

        return HttpToolsProtocol
    except ImportError:  # httptools not installed: uvicorn's pure-Python h11 protocol
        from uvicorn.protocols.http.h11_impl import H11Protocol

        return H11Protocol


def deadline_protocol(header_timeout_s: float):
    """Returns a uvicorn HTTP protocol class closing connections whose request headers are not
    complete ``header_timeout_s`` after the connection opened or its previous response ended."""
    base = _base_protocol()

    class HeaderDeadlineProtocol(base):
        header_timeout = header_timeout_s

        def connection_made(self, transport) -> None:
            super().connection_made(transport)
            self._header_timer = None
            self._arm_header_deadline()

        def on_response_complete(self) -> None:
            super().on_response_complete()
            self._arm_header_deadline()

        def connection_lost(self, exc) -> None:
            if self._header_timer is not None:
                self._header_timer.cancel()
            super().connection_lost(exc)

        def shutdown(self) -> None:
            if self.cycle is None:
                # accepted before the listener closed, its first request not parsed yet (the
                # bytes may be waiting): answer it and close then; the deadlines bound the wait
                self.deadline = time.monotonic()
                return
            super().shutdown()

        def _arm_header_deadline(self) -> None:
            if self._header_timer is not None:
                self._header_timer.cancel()
            if not self.transport.is_closing():
                self._arm_cycle = self.cycle  # the cycle a complete header block would replace
                self._header_timer = self.loop.call_later(self.header_timeout, self._header_deadline)

        def _header_deadline(self) -> None:
            self._header_timer = None
            idle = self.cycle is None or self.cycle.response_complete  # none being answered
            if idle and self.cycle is self._arm_cycle and not self.transport.is_closing():
                self.transport.close()  # no request started since: silent or partial headers

    HeaderDeadlineProtocol.__qualname__ = f"HeaderDeadline{base.__name__}"
    return HeaderDeadlineProtocol
