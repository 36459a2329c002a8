"""The request body limit: a pure ASGI middleware answering 413 above ``CADRET_MAX_BODY_BYTES``
(or a path's own limit: snapshot uploads, ``CADRET_MAX_SNAPSHOT_BYTES``)."""

from __future__ import annotations

from service.errors import error_json


class BodyLimitMiddleware:
    """Pure ASGI middleware answering 413 to bodies above ``max_bytes`` (declared or streamed);
    ``per_path`` maps an exact path to its own (limit, name of its setting)."""

    def __init__(self, app, max_bytes: int, per_path: dict[str, tuple[int, str]] | None = None) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.per_path = dict(per_path or {})

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit, setting = self.per_path.get(scope.get("path", ""), (self.max_bytes, "CADRET_MAX_BODY_BYTES"))
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > limit:
            await self._reject(scope, receive, send, limit, setting)
            return
        seen = 0
        too_large = False

        async def limited_receive():
            nonlocal seen, too_large
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    too_large = True
                    raise _BodyTooLarge
            return message

        started = False
        replaced = False

        async def send_wrapper(message) -> None:
            nonlocal started, replaced
            if too_large:
                # the app reacted to the cut-off body (FastAPI answers 400): answer 413 instead
                if not replaced and not started:
                    replaced = True
                    await self._reject(scope, receive, send, limit, setting)
                return
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, send_wrapper)
        except _BodyTooLarge:
            if not started and not replaced:
                await self._reject(scope, receive, send, limit, setting)
        except Exception:
            if too_large and not started and not replaced:
                await self._reject(scope, receive, send, limit, setting)
            else:
                raise

    async def _reject(self, scope, receive, send, limit: int, setting: str) -> None:
        response = error_json(413, "body_too_large", f"request body exceeds {setting} = {limit} bytes")
        await response(scope, receive, send)


class _BodyTooLarge(Exception):
    """Raised into the app by ``receive`` once the streamed body passes the limit."""
