"""The request body limit and request body decoding: a pure ASGI middleware.

Bodies above ``CADRET_MAX_BODY_BYTES`` (declared or streamed; or a path's own limit: snapshot
uploads, ``CADRET_MAX_SNAPSHOT_BYTES``) get a 413. A body sent with
``Content-Encoding: gzip`` is decompressed here, as it streams in, at most the limit plus one
byte at a time, so the limit holds for the decoded size too and a gzip bomb costs the limit in
memory, never its expanded size; the app behind sees the decoded body without the encoding
header. A broken gzip stream is a 400, an encoding other than gzip a 415.
"""

from __future__ import annotations

import asyncio
import zlib

from service.errors import ServiceError, error_json

ENCODINGS = ("gzip",)
_IDENTITY = ("", "identity")
_GZIP = ("gzip", "x-gzip")
_GZIP_WBITS = 16 + zlib.MAX_WBITS  # the gzip container, not raw deflate or zlib


class BodyLimitMiddleware:
    """Pure ASGI middleware answering 413 to bodies above ``max_bytes`` (declared, streamed or
    decompressed) and decoding gzip request bodies; ``per_path`` maps an exact path to its own
    (limit, name of its setting)."""

    def __init__(self, app, max_bytes: int, per_path: dict[str, tuple[int, str]] | None = None) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.per_path = dict(per_path or {})

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit, setting = self.per_path.get(scope.get("path", ""), (self.max_bytes, "CADRET_MAX_BODY_BYTES"))
        headers = dict(scope.get("headers") or [])
        declared = headers.get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > limit:
            await self._too_large(limit, setting)(scope, receive, send)
            return
        codings = [c.strip() for c in headers.get(b"content-encoding", b"").decode("latin-1").lower().split(",")]
        codings = [c for c in codings if c not in _IDENTITY]
        gunzip = None
        if codings:
            if len(codings) > 1 or codings[0] not in _GZIP:
                await self._unsupported(scope, receive, send, ", ".join(codings))
                return
            gunzip = _Gunzip(limit)
            # the app reads the decoded body: neither the encoding nor the encoded length applies to it
            scope = dict(scope, headers=[(k, v) for k, v in scope["headers"]
                                         if k not in (b"content-encoding", b"content-length")])
        seen = 0
        failure = None  # the response answered instead of the app's, once the body is refused

        async def limited_receive():
            nonlocal seen, failure
            message = await receive()
            if message["type"] == "http.request":
                body = message.get("body", b"")
                seen += len(body)
                if seen > limit:
                    failure = self._too_large(limit, setting)
                    raise _BodyRefused
                if gunzip is not None:
                    try:
                        # off the event loop: zlib releases the GIL, and a piece may expand to the limit
                        body = await asyncio.to_thread(gunzip.feed, body, not message.get("more_body", False))
                    except _BodyTooLarge:
                        failure = self._too_large(limit, setting, decoded=True)
                        raise _BodyRefused from None
                    except zlib.error as exc:
                        failure = error_json(400, "malformed_body", f"body: not a valid gzip stream ({exc})", "body")
                        raise _BodyRefused from None
                    message = dict(message, body=body)
            return message

        started = False
        replaced = False

        async def send_wrapper(message) -> None:
            nonlocal started, replaced
            if failure is not None:
                # the app reacted to the cut-off body (FastAPI answers 400 or 500): answer ours instead
                if not replaced and not started:
                    replaced = True
                    await failure(scope, receive, send)
                return
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, send_wrapper)
        except Exception:
            if failure is None:
                raise
        if failure is not None and not started and not replaced:
            await failure(scope, receive, send)

    @staticmethod
    def _too_large(limit: int, setting: str, decoded: bool = False):
        what = "decompressed request body" if decoded else "request body"
        return error_json(413, "body_too_large", f"{what} exceeds {setting} = {limit} bytes")

    async def _unsupported(self, scope, receive, send, coding: str) -> None:
        message = f"content-encoding {coding!r} is not read here; send one of: {', '.join(ENCODINGS)} (or none)"
        response = error_json(415, "unsupported_media_type", message, "content-encoding",
                              details=[{"field": "content-encoding", "message": message, "accepted": list(ENCODINGS)}])
        response.headers["Accept-Encoding"] = ", ".join(ENCODINGS)  # RFC 9110 15.5.16
        await response(scope, receive, send)


class _Gunzip:
    """Incremental gzip decoding (members one after the other, as gzip allows) of at most
    ``limit`` bytes out."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self.out = 0
        self.decoder = zlib.decompressobj(_GZIP_WBITS)

    def feed(self, data: bytes, final: bool) -> bytes:
        """Returns the decoded bytes of the next piece of the stream.

        Raises:
            _BodyTooLarge: more than ``limit`` bytes decoded in all. zlib.error: not gzip, or
                ``final`` and the stream is cut short.
        """
        pieces = []
        while data:
            # never more than one byte past the limit, whatever the ratio of the stream
            piece = self.decoder.decompress(data, self.limit - self.out + 1)
            self.out += len(piece)
            if self.out > self.limit:
                raise _BodyTooLarge
            pieces.append(piece)
            if self.decoder.eof:
                data = self.decoder.unused_data
                if data:
                    self.decoder = zlib.decompressobj(_GZIP_WBITS)
            else:
                data = self.decoder.unconsumed_tail
        if final and not self.decoder.eof:
            raise zlib.error("the stream ends before its gzip trailer")
        return b"".join(pieces)


class _BodyRefused(ServiceError):
    """Raised into the app by ``receive`` once the body is refused (too large, not decodable).
    A ServiceError, so the app answers it as a client mistake (not a logged 500); the
    middleware then sends its own answer in place of the app's."""

    status = 400
    code = "body_refused"

    def __init__(self) -> None:
        super().__init__("request body refused")


class _BodyTooLarge(Exception):
    """The decoded body passed the limit."""
