"""The proxy similarity itself used for brute-force retrieval (the paper's appendix, Table 7).

Every test query is compared with every database CAD by P (``model.proxy``): its 5 views are
rendered and described, then masked IoU and view-weighted descriptor cosines are computed
against all CADs. The CADs' features are precomputed once (and cached), as a brute-force
service would; the time per query counts the query's rendering, description and the
comparison with the whole database — the cost the learned embedding avoids.
Variants: geometric only, perceptual only, combined (0.3 / 0.7).
"""

from __future__ import annotations

import time

from evaluation.baselines.base import MethodResult

VARIANTS = ("geometric", "perceptual", "combined")
_MEMO: dict[int, tuple] = {}  # one computation of both components per benchmark and run


def query_components(occupancy, mask, scale, cad_occupancy, cad_scale, cad_desc, config):
    """Returns F_geo (Q, C), F_percep (Q, C) of queries against CADs whose descriptors
    ``cad_desc`` (C, V, D) float32 are precomputed, and the seconds each part took."""
    from model.proxy import ProxyObjects, compute_features
    from model.proxy.geometric import geometric_similarity
    from model.proxy.perceptual import perceptual_similarity

    t0 = time.perf_counter()
    geo = geometric_similarity(occupancy, mask, scale, cad_occupancy, cad_scale, config.scale_tau)
    t1 = time.perf_counter()
    feats = compute_features(ProxyObjects(occupancy, scale, mask), config)
    percep = perceptual_similarity(feats.desc.astype("float32"), feats.coverage, cad_desc)
    return geo, percep, t1 - t0, time.perf_counter() - t1


def _components(benchmark, context):
    """Returns (F_geo (Q, C), F_percep (Q, C), geo seconds, percep seconds, config)."""
    memo = _MEMO.get(id(benchmark))
    if memo is not None and memo[0] is benchmark:
        return memo[1]
    from evaluation.baselines.weak import proxy_cache
    from model.proxy import ProxyConfig, ProxyObjects

    config = ProxyConfig()
    cads = ProxyObjects(benchmark.cad_occupancy, benchmark.cad_scale)
    # database side precomputed once (and cached across runs), as a brute-force service would
    cad_feats = proxy_cache(benchmark, context).features(cads, config, "cads")
    cad_desc = cad_feats.desc.astype("float32")
    q = benchmark.queries
    geo, percep, t_geo, t_percep = query_components(
        q.occupancy, q.mask, q.scale, benchmark.cad_occupancy, benchmark.cad_scale, cad_desc, config)
    out = (geo, percep, t_geo, t_percep, config)
    _MEMO.clear()
    _MEMO[id(benchmark)] = (benchmark, out)
    return out


def score_variant(benchmark, context, variant: str) -> MethodResult:
    """Returns the brute-force proxy scores of one variant and its time per query."""
    from model.proxy.similarity import combine

    if variant not in VARIANTS:
        raise ValueError(f"proxy variant must be one of {VARIANTS}, got {variant!r}")
    geo, percep, t_geo, t_percep, config = _components(benchmark, context)
    scores = combine({"geometric": geo, "perceptual": percep}, config, variant)
    seconds = {"geometric": t_geo, "perceptual": t_percep, "combined": t_geo + t_percep}[variant]
    return MethodResult(
        scores=scores,
        seconds_per_query=seconds / max(benchmark.num_queries, 1),
        notes={"proxy": config.key(), "source": variant, "supervision": "none (the proxy itself)"},
    )


def score_geo(benchmark, context) -> MethodResult:
    """Brute-force retrieval with F_geo (masked IoU) alone."""
    return score_variant(benchmark, context, "geometric")


def score_percep(benchmark, context) -> MethodResult:
    """Brute-force retrieval with F_percep alone."""
    return score_variant(benchmark, context, "perceptual")


def score_combined(benchmark, context) -> MethodResult:
    """Brute-force retrieval with the combined P (0.7 F_percep + 0.3 F_geo)."""
    return score_variant(benchmark, context, "combined")
