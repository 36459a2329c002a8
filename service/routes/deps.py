"""Dependencies shared by the routes: the settings, the live snapshot, the rebuild manager."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Header, Request

from service.errors import NotReadyError
from service.rebuild import check_admin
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


async def require_admin(
    settings: SettingsDep, authorization: Annotated[str | None, Header()] = None
) -> None:
    """Raises 403 when admin is disabled, 401 for a missing or wrong bearer token."""
    check_admin(settings, authorization)


ServingDep = Annotated[ServingIndex, Depends(get_serving)]
AdminDep = Depends(require_admin)
