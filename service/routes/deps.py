"""What the routes share: the settings and live snapshot dependencies, the parse of JSON bodies
the routes read themselves, admin authentication, and the path policy of admin requests."""

from __future__ import annotations

import hmac
import json
from pathlib import Path
from typing import Annotated

from fastapi import Depends, Header, Request
from pydantic import BaseModel, ValidationError

from service.errors import (
    AdminDisabledError,
    ForbiddenPathError,
    InvalidInputError,
    InvalidRequestError,
    MalformedJsonError,
    NotReadyError,
    UnauthorizedError,
)
from service.settings import Settings
from service.state import ServingIndex


async def get_settings(request: Request) -> Settings:
    """Returns the settings of the app serving ``request`` (async, so it runs on the event loop
    instead of a thread-pool hop per request)."""
    return request.app.state.settings


SettingsDep = Annotated[Settings, Depends(get_settings)]


def current_serving(app) -> ServingIndex:
    """Returns the app's live index snapshot; NotReadyError (503) before the first index."""
    current = app.state.holder.current
    if current is None:
        raise NotReadyError(f"no index loaded yet ({app.state.startup.describe()})")
    return current


async def get_serving(request: Request) -> ServingIndex:
    """Returns the live index snapshot (held for the whole request); 503 before the first index.

    async: FastAPI runs a plain `def` dependency in its thread pool, a thread hop per request
    for an attribute read."""
    return current_serving(request.app)


def parse_json(raw: bytes, model: type[BaseModel], field: str = "body") -> BaseModel:
    """Returns ``model`` validated from a raw JSON body (whatever its content-type; ``field``:
    what JSON errors name, a multipart body's part): the routes that read their bodies
    themselves (after authentication, off the event loop, or from a multipart part).

    pydantic-core parses and validates in one pass. JSON it rejects goes through Python's json
    module once more: what that parses (NaN literals, say) is validated as FastAPI would, and
    what it cannot parse is a MalformedJsonError naming the character.

    Raises:
        MalformedJsonError: not JSON. InvalidRequestError: not a ``model`` (names the field).
    """
    try:
        return model.model_validate_json(raw)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        if not any(e.get("type") == "json_invalid" for e in errors):
            raise InvalidRequestError(errors) from None
    try:
        data = json.loads(raw)
    except UnicodeDecodeError:
        raise MalformedJsonError(None, "not UTF-8 text", field) from None
    except json.JSONDecodeError as exc:
        raise MalformedJsonError(exc.pos, exc.msg, field) from None
    except RecursionError:
        raise MalformedJsonError(None, "nested too deeply", field) from None
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise InvalidRequestError(exc.errors(include_url=False)) from None


def is_admin(settings: Settings, authorization: str | None) -> bool:
    """Whether ``authorization`` carries the admin token (admin enabled and the token right)."""
    try:
        check_admin(settings, authorization)
    except (AdminDisabledError, UnauthorizedError):
        return False
    return True


def check_admin(settings: Settings, authorization: str | None) -> None:
    """Raises unless ``authorization`` is ``Bearer <CADRET_ADMIN_TOKEN>`` (constant-time compare)."""
    if settings.admin_token is None or not settings.admin_token.get_secret_value():
        raise AdminDisabledError("admin endpoints are disabled: CADRET_ADMIN_TOKEN is not set")
    scheme, _, given = (authorization or "").partition(" ")
    expected = settings.admin_token.get_secret_value().encode("utf-8")
    ok = hmac.compare_digest(given.strip().encode("utf-8"), expected)
    if scheme.lower() != "bearer" or not ok:
        raise UnauthorizedError("missing or wrong bearer token", "Authorization")


def allowed_path(settings: Settings, raw: str, field: str, also: tuple[Path, ...] = ()) -> Path:
    """Returns ``raw`` resolved when it lies under an allowed root (``CADRET_ALLOWED_ROOTS`` or
    one of ``also``); ForbiddenPathError otherwise, InvalidInputError when it is no folder."""
    try:
        path = Path(raw).expanduser().resolve()
    except (ValueError, OSError, RuntimeError) as exc:  # a NUL, a component over the name limit, ~nosuchuser
        raise InvalidInputError(f"{field} is not a usable path ({exc})", field) from None
    roots = [Path(r).expanduser().resolve() for r in settings.allowed_roots] + [
        p.resolve() for p in also
    ]
    if not any(path == r or path.is_relative_to(r) for r in roots):
        raise ForbiddenPathError(
            f"{field} {raw!r} is not under CADRET_ALLOWED_ROOTS "
            f"({', '.join(map(str, settings.allowed_roots)) or 'none configured'})",
            field,
        )
    if not path.is_dir():
        raise InvalidInputError(f"{field} {raw!r} is not a folder", field)
    return path


async def require_admin(
    settings: SettingsDep, authorization: Annotated[str | None, Header()] = None
) -> None:
    """Raises 403 when admin is disabled, 401 for a missing or wrong bearer token."""
    check_admin(settings, authorization)


ServingDep = Annotated[ServingIndex, Depends(get_serving)]
AdminDep = Depends(require_admin)
