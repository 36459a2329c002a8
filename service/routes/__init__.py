"""HTTP routes, one module per area; ``ROUTERS`` lists them for the app factory."""

from service.routes.cads import router as cads_router
from service.routes.health import router as health_router
from service.routes.index import router as index_router
from service.routes.retrieve import router as retrieve_router
from service.routes.scene import router as scene_router
from service.routes.web import router as web_router

ROUTERS = (retrieve_router, scene_router, index_router, cads_router, health_router, web_router)
