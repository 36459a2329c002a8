"""The retrieval service (the only package importing FastAPI).

Public surface: ``service.app.create_app(settings) -> FastAPI``, ``service.settings.Settings``
(``CADRET_*`` environment), ``service.schemas`` (the HTTP models), ``cadret serve`` /
``cadret retrieve`` (``service.commands``). The HTTP API is described in docs/API.md.
"""
