"""Proxy similarity on constructed cases: renderer, descriptors, masked IoU, P, cache."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from model.proxy import (
    Describer,
    PerceptualConfig,
    ProxyCache,
    ProxyConfig,
    ProxyObjects,
    RenderConfig,
    build_vgg19_features,
    combine,
    compute_features,
    load_vgg_weights,
    masked_iou,
    proxy_components,
    render_views,
)
from model.proxy.perceptual import VGG_LAYERS

R = 32


def _shapes() -> tuple[np.ndarray, np.ndarray]:
    """Returns 6 distinct solid CAD-like grids (6, R, R, R) and unit scales (6, 3)."""
    grids = np.zeros((6, R, R, R), dtype=bool)
    grids[0, 2:30, 2:30, 2:30] = True  # cube
    grids[1, 2:30, 2:8, 2:30] = True  # slab at the bottom
    grids[1, 2:8, 8:30, 2:30] = True  # + a wall: an L
    x, y, z = np.meshgrid(*(np.arange(R) + 0.5 - R / 2,) * 3, indexing="ij")
    grids[2] = (x**2 + z**2 <= 14**2) & (np.abs(y) <= 14)  # cylinder (up axis y)
    grids[3] = x**2 + y**2 + z**2 <= 14**2  # ball
    grids[4, 2:30, 24:30, 2:30] = True  # table: top + 4 legs
    for lx in (2, 26):
        for lz in (2, 26):
            grids[4, lx : lx + 4, 2:24, lz : lz + 4] = True
    grids[5, 2:30, 2:30, 2:30] = True  # hollow-front box (a cabinet without a door)
    grids[5, 6:26, 6:26, 2:26] = False
    scale = np.array([[1, 1, 1], [1, 0.8, 0.6], [0.7, 1, 0.7], [1, 1, 1], [1, 0.6, 0.8], [0.8, 1, 0.5]])
    return grids, (scale / np.linalg.norm(scale, axis=1, keepdims=True)).astype(np.float32)


def _scan_of(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Returns a scan-like shell (surface voxels) of a solid grid and its observed space.

    The sensor sees the free space around the object and its surface, not its inside.
    """
    from scipy import ndimage

    inside = ndimage.binary_erosion(grid, border_value=0)
    return grid & ~inside, ~inside


@pytest.fixture(scope="module")
def objects() -> tuple[ProxyObjects, ProxyObjects]:
    cads, scale = _shapes()
    shells, masks = zip(*(_scan_of(g) for g in cads), strict=True)
    return ProxyObjects(np.stack(shells), scale, np.stack(masks)), ProxyObjects(cads, scale)


def test_render_shapes_range_and_coverage():
    grids, scale = _shapes()
    comp, cov = render_views(grids[0], scale[0])
    assert comp.shape == (5, 3, 128, 128) and comp.dtype == np.float32
    assert cov.shape == (5, 128, 128)
    fg = comp.transpose(1, 0, 2, 3)[:, cov]  # (3, pixels)
    assert fg.min() >= 0.0 and fg.max() <= 2 / 3 + 1e-6
    assert np.all(comp.transpose(1, 0, 2, 3)[:, ~cov] == 0)
    # the whole object is in view: no covered pixel on the image border
    assert not cov[:, 0, :].any() and not cov[:, -1, :].any() and not cov[:, :, 0].any()
    assert 0.05 < cov.mean() < 0.6
    empty_comp, empty_cov = render_views(np.zeros((R, R, R), bool), scale[0])
    assert not empty_cov.any() and not empty_comp.any()


def test_render_nearer_is_brighter_and_aspect_follows_scale():
    grid = np.zeros((R, R, R), dtype=bool)
    grid[2:30, 2:30, 2:30] = True
    # front view (azimuth 180, elevation -25 sees the front face -Z most): a plate at the front
    # renders brighter than the same plate at the back
    front, back = grid.copy(), grid.copy()
    front[:, :, 8:] = False
    back[:, :, :24] = False
    s = np.full(3, 1 / np.sqrt(3), dtype=np.float32)
    cf, vf = render_views(front, s)
    cb, vb = render_views(back, s)
    assert cf[1].sum(axis=0)[vf[1]].mean() > cb[1].sum(axis=0)[vb[1]].mean()
    # a box twice as wide as high covers a wider than high silhouette from the front
    wide = np.array([2.0, 1.0, 1.0], dtype=np.float32)
    _, cov = render_views(grid, wide / np.linalg.norm(wide), RenderConfig(views=((180, 0),)))
    cols = np.flatnonzero(cov[0].any(axis=0))
    rows = np.flatnonzero(cov[0].any(axis=1))
    assert (cols[-1] - cols[0]) == pytest.approx(2 * (rows[-1] - rows[0]), rel=0.1)


def test_render_rejects_bad_input():
    with pytest.raises(ValueError, match="occupancy"):
        render_views(np.zeros((R, R, R), dtype=np.float32), np.ones(3))
    with pytest.raises(ValueError, match="scale"):
        render_views(np.zeros((R, R, R), dtype=bool), np.array([1.0, np.nan, 1.0]))


@pytest.mark.parametrize("descriptor", ["pooled", "none", "vgg"])
def test_identical_objects_score_highest(objects, descriptor):
    scans, cads = objects
    # VGG at 64^2 keeps the test fast; the descriptor's behaviour does not depend on the size
    render = RenderConfig(image_size=64 if descriptor == "vgg" else 128)
    perceptual = PerceptualConfig(descriptor=descriptor, batch_size=30, grid=16)
    cfg = ProxyConfig(perceptual=perceptual, render=render)
    comps = proxy_components(scans, compute_features(scans, cfg), cads, compute_features(cads, cfg), cfg)
    for source in ("combined", "geometric") + (("perceptual",) if descriptor != "none" else ()):
        p = combine(comps, cfg, source)  # (6, 6)
        assert np.array_equal(p.argmax(axis=1), np.arange(6)), (source, p.round(2))


def test_masked_iou_ignores_unseen_voxels():
    rng = np.random.default_rng(0)
    scan = rng.random((1, R, R, R)) < 0.2
    mask = np.zeros((1, R, R, R), dtype=bool)
    mask[:, :, :16] = True  # only the lower half was seen
    scan &= mask
    cad = rng.random((1, R, R, R)) < 0.3
    base = masked_iou(scan, mask, cad)
    changed = cad.copy()
    changed[:, :, 16:] = ~changed[:, :, 16:]  # rewrite everything unseen
    assert masked_iou(scan, mask, changed) == pytest.approx(base, abs=0)
    changed_seen = cad.copy()
    changed_seen[:, :, :4] = ~changed_seen[:, :, :4]
    assert masked_iou(scan, mask, changed_seen)[0, 0] != pytest.approx(base[0, 0])
    # identical inside the mask: IoU 1 whatever lies outside
    assert masked_iou(scan, mask, scan | ~mask)[0, 0] == pytest.approx(1.0)


def test_masked_iou_matches_naive_reference():
    rng = np.random.default_rng(1)
    scans = rng.random((5, 8, 8, 8)) < 0.3
    masks = rng.random((5, 8, 8, 8)) < 0.7
    cads = rng.random((4, 8, 8, 8)) < 0.4
    got = masked_iou(scans, masks, cads, chunk=2)
    for i in range(5):
        for j in range(4):
            s, c = scans[i] & masks[i], cads[j] & masks[i]
            union = np.count_nonzero(s | c)
            ref = np.count_nonzero(s & c) / union if union else 0.0
            assert got[i, j] == pytest.approx(ref, abs=1e-6)


def test_rescaling_matches_cad_stretched_to_the_box():
    import trimesh

    from geometry import OrientedBox, crop_mesh_points, voxelize_mesh, voxelize_points

    # a cross-shaped CAD; "scans" of the same shape, as is and stretched to other proportions
    cad_mesh = trimesh.util.concatenate(
        [trimesh.creation.box([1.0, 0.2, 0.6]), trimesh.creation.box([0.2, 0.8, 0.6])]
    )
    cad = voxelize_mesh(cad_mesh)
    other = voxelize_mesh(trimesh.creation.box([1.0, 0.8, 0.6]))

    def scan_of(stretch):
        mesh = cad_mesh.copy()
        mesh.vertices = mesh.vertices * np.asarray(stretch)
        lo, hi = mesh.bounds
        box = OrientedBox((lo + hi) / 2, hi - lo, np.eye(3))
        return voxelize_points(crop_mesh_points(mesh, box), box.extents)

    same, stretched = scan_of([1.0, 1.0, 1.0]), scan_of([2.0, 0.7, 1.3])
    mask = np.ones((2, R, R, R), dtype=bool)
    iou = masked_iou(np.stack([same.occupancy, stretched.occupancy]), mask,
                     np.stack([cad.occupancy, other.occupancy]))  # (2 scans, 2 CADs)
    # stretching the object to its box changes nothing in the grid: same IoU as unstretched
    assert iou[1, 0] == pytest.approx(iou[0, 0], abs=0.03)
    assert iou[1, 0] > iou[1, 1] + 0.1
    assert not np.allclose(stretched.scale, cad.scale)  # proportions live in the scale only


def test_chunked_equals_unchunked(objects):
    scans, cads = objects
    cfg = ProxyConfig(scale_tau=0.3)
    fs, fc = compute_features(scans, cfg), compute_features(cads, cfg)
    whole = proxy_components(scans, fs, cads, fc, cfg, chunk=1000)
    for chunk in (1, 4):
        part = proxy_components(scans, fs, cads, fc, cfg, chunk=chunk)
        for key in whole:
            np.testing.assert_allclose(part[key], whole[key], rtol=0, atol=1e-5)
    # the scale agreement only lowers F_geo, and leaves identical proportions untouched
    plain = proxy_components(scans, fs, cads, fc, ProxyConfig())
    assert np.all(whole["geometric"] <= plain["geometric"] + 1e-6)
    np.testing.assert_allclose(np.diag(whole["geometric"]), np.diag(plain["geometric"]), atol=1e-5)


def test_cache_hit_and_invalidation(tmp_path, objects):
    scans, cads = objects
    cache = ProxyCache(tmp_path)
    cfg = ProxyConfig()
    p1 = cache.matrix(scans, cads, cfg)
    assert cache.hits == 0
    p2 = cache.matrix(scans, cads, cfg)
    np.testing.assert_array_equal(p1, p2)
    assert cache.hits == 2 and cache.misses > 0
    # another weighting reuses the cached components
    misses = cache.misses
    cache.matrix(scans, cads, ProxyConfig(weight_percep=0.5, weight_geo=0.5))
    assert cache.misses == misses
    # a changed scan invalidates P and the scan features, not the CAD features
    occ = scans.occupancy.copy()
    occ[0] = occ[3]  # scan 0 becomes another shape
    changed = ProxyObjects(occ, scans.scale, scans.mask)
    hits = cache.hits
    p3 = cache.matrix(changed, cads, cfg)
    assert cache.hits == hits + 1  # only the CAD features
    assert not np.allclose(p3[0], p1[0]) and np.allclose(p3[1:], p1[1:])
    # a damaged P file fails its checksum and is recomputed
    (latest,) = [p for p in tmp_path.glob("P-*-geometric.json")
                 if json.loads(p.read_text())["key"]["scans"] == changed.content_hash()]
    manifest = json.loads(latest.read_text())
    (tmp_path / manifest["file"]).write_bytes(b"garbage")
    np.testing.assert_array_equal(cache.matrix(changed, cads, cfg), p3)
    assert not list(tmp_path.glob("*.tmp"))


def test_vgg_names_match_torchvision_and_load_from_file(tmp_path):
    net = build_vgg19_features()
    keys = list(net.state_dict())
    convs = [0, 2, 5, 7, 10, 12, 14, 16, 19, 21, 23, 25]
    assert keys == [f"features.{i}.{p}" for i in convs for p in ("weight", "bias")]
    assert isinstance(net.features[VGG_LAYERS - 1], torch.nn.MaxPool2d)
    # a whole torchvision-style vgg19 state dict (with classifier entries) loads
    torch.manual_seed(1)
    source = build_vgg19_features()
    state = dict(source.state_dict())
    state["classifier.0.weight"] = torch.zeros(2, 2)
    path = tmp_path / "vgg19.pth"
    torch.save(state, path)
    load_vgg_weights(net, path)
    for k in keys:
        assert torch.equal(net.state_dict()[k], source.state_dict()[k])
    out = net.features(torch.zeros(1, 3, 128, 128))
    assert out.shape == (1, 512, 8, 8)
    desc = Describer(PerceptualConfig(descriptor="vgg", vgg_weights=str(path)))
    assert desc(np.random.default_rng(0).random((1, 5, 3, 128, 128), dtype=np.float32)).shape == (1, 5, 8192)
    del state["features.10.weight"]
    torch.save(state, path)
    with pytest.raises(ValueError, match="features.10.weight"):
        load_vgg_weights(net, path)
    with pytest.raises(ValueError, match="vgg_weights"):
        PerceptualConfig(descriptor="vgg", vgg_weights=str(tmp_path / "absent.pth"))


def test_with_real_size_weighs_each_scan_row_by_the_size_agreement_and_skips_unknown_sizes():
    from model.proxy.similarity import with_real_size

    p = np.array([[0.5, 0.4, 0.3], [0.2, 0.9, 0.1], [0.6, 0.6, 0.6]], np.float32)
    cads = np.array([1.0, 2.0, np.nan])
    before = p.copy()
    out = with_real_size(p, np.array([1.0, 4.0, np.nan]), cads, tau=2.0)
    expect = p.astype(np.float64).copy()
    expect[0, 1] *= np.exp(-np.log(0.5) ** 2 / 4)
    expect[1, 0] *= np.exp(-np.log(4.0) ** 2 / 4)
    expect[1, 1] *= np.exp(-np.log(2.0) ** 2 / 4)
    assert np.allclose(out, expect, atol=1e-6) and out.dtype == np.float32
    assert np.array_equal(out[2], p[2]) and np.array_equal(out[:, 2], p[:, 2])  # no size: untouched
    assert np.array_equal(p, before)  # the input is not changed
