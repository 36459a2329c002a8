"""``X-Request-ID``: each request's id, accepted from the client or generated, echoed on the
answer and written in the service's error logs.

A pure ASGI middleware (the outermost layer, so 413s and 500s carry the id too) sets a
context variable that the error handlers read (``current_request_id``); the asyncio task of
a request carries it into everything the request awaits.
"""

from __future__ import annotations

import contextvars
import re
import uuid

HEADER = b"x-request-id"
# what a proxy or client may send (uuids, hex, ULIDs, `trace-id:span` forms); anything else
# is replaced, so that a header never injects text into the logs
_ACCEPTED = re.compile(rb"[A-Za-z0-9._:@/+=-]{1,128}")
_request_id: contextvars.ContextVar[str | None] = contextvars.ContextVar("cadret_request_id", default=None)


def current_request_id() -> str | None:
    """Returns the id of the request being handled (None outside a request)."""
    return _request_id.get()


class RequestIdMiddleware:
    """Pure ASGI middleware: takes a well-formed ``X-Request-ID`` or makes one (uuid4 hex),
    stores it in ``scope["state"]["request_id"]`` and the context, and adds it to the answer."""

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        given = next((v for k, v in scope.get("headers") or () if k == HEADER), None)
        rid = given.decode("ascii") if given is not None and _ACCEPTED.fullmatch(given) else uuid.uuid4().hex
        scope.setdefault("state", {})["request_id"] = rid
        token = _request_id.set(rid)
        raw = rid.encode("ascii")

        async def send_with_id(message) -> None:
            if message["type"] == "http.response.start":
                headers = [(k, v) for k, v in message.get("headers", ()) if k.lower() != HEADER]
                message = {**message, "headers": headers + [(HEADER, raw)]}
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        finally:
            _request_id.reset(token)
