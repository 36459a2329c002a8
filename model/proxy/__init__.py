"""Proxy similarity P = 0.7 F_percep + 0.3 F_geo (METHOD.md 5.2): render, perceptual, geometric."""

from model.proxy.geometric import geometric_similarity, masked_iou, scale_agreement
from model.proxy.perceptual import (
    Describer,
    PerceptualConfig,
    build_vgg19_features,
    load_vgg_weights,
    perceptual_similarity,
)
from model.proxy.render import VIEWS, RenderConfig, camera_axes, render_views, surface_points
from model.proxy.similarity import (
    SOURCES,
    ObjectFeatures,
    ProxyCache,
    ProxyConfig,
    ProxyObjects,
    combine,
    compute_features,
    proxy_components,
    proxy_matrix,
)

__all__ = [
    "SOURCES",
    "VIEWS",
    "Describer",
    "ObjectFeatures",
    "PerceptualConfig",
    "ProxyCache",
    "ProxyConfig",
    "ProxyObjects",
    "RenderConfig",
    "build_vgg19_features",
    "camera_axes",
    "combine",
    "compute_features",
    "geometric_similarity",
    "load_vgg_weights",
    "masked_iou",
    "perceptual_similarity",
    "proxy_components",
    "proxy_matrix",
    "render_views",
    "scale_agreement",
    "surface_points",
]
