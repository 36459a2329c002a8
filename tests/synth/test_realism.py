"""The sim-to-real report: each statistic on hand-made crops with known answers, the domain
classifier on sets whose separability is known, and the real-data side on scene0000_00
(skipped when ../shared/realdata is absent)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from geometry import DEFAULT_GRID, OrientedBox
from synth.scans.domain_classifier import domain_auc, pooled_features, roc_auc
from synth.scans.realism import (
    FLOOR_L,
    OTHER_L,
    OWN,
    UNANNOTATED_L,
    WALL_L,
    crop_statistics,
    instance_crop,
    point_density,
    surface_completeness,
)

BOX = OrientedBox(np.array([1.0, 2.0, 0.5]), np.array([1.4, 0.7, 2.8]), np.eye(3))


def _uniform(rng, n, lo, hi):
    """(n, 3) world points uniform in the box-frame range [lo, hi] (fractions of the extents)."""
    local = rng.uniform(lo, hi, size=(n, 3)) * BOX.extents
    return BOX.box_to_world(local)


def test_clutter_floor_and_wall_shares_count_the_samples_inside_the_padded_box():
    rng = np.random.default_rng(0)
    pts = np.vstack([_uniform(rng, 500, -0.45, 0.45),  # own
                     _uniform(rng, 200, -0.45, 0.45),  # annotated neighbour
                     _uniform(rng, 100, -0.45, 0.45),  # unannotated
                     _uniform(rng, 150, -0.45, 0.45),  # floor
                     _uniform(rng, 50, -0.45, 0.45),  # wall
                     _uniform(rng, 400, 0.7, 0.9)])  # beyond the padding: not in the crop
    lab = np.repeat([OWN, OTHER_L, UNANNOTATED_L, FLOOR_L, WALL_L, OTHER_L], [500, 200, 100, 150, 50, 400])
    st = crop_statistics(pts, lab, BOX)
    assert st["points"] == 1000
    assert st["clutter_share"] == pytest.approx(0.3)
    assert st["neighbour_share"] == pytest.approx(0.2)
    assert st["unannotated_share"] == pytest.approx(0.1)
    assert st["floor_share"] == pytest.approx(0.15)
    assert st["wall_share"] == pytest.approx(0.05)


def test_occupied_share_counts_inner_voxels():
    spec = DEFAULT_GRID
    centers = spec.voxel_centers(BOX.extents)  # (R, R, R, 3) box frame
    p = spec.padding
    picked = [(p, p, p), (p + 3, p + 5, p + 7), (spec.resolution - p - 1,) * 3]
    outside = [(0, 0, 0), (1, 10, 10)]  # padding voxels do not count
    local = np.array([centers[i] for i in picked + outside])
    st = crop_statistics(BOX.box_to_world(local), np.full(len(local), OWN), BOX)
    assert st["occupied_share"] == pytest.approx(3 / spec.inner**3)


def test_box_tightness_is_the_percentile_span_over_the_extent():
    rng = np.random.default_rng(1)
    full = crop_statistics(_uniform(rng, 20000, -0.5, 0.5), np.zeros(20000, int), BOX)
    assert full["box_tightness"] == pytest.approx(0.98, abs=0.01)  # p1..p99 of a uniform fill
    local = rng.uniform(-0.5, 0.5, size=(20000, 3)) * BOX.extents
    local[:, 0] = local[:, 0] / 2 - BOX.extents[0] / 4  # the points fill only half of X
    half = crop_statistics(BOX.box_to_world(local), np.zeros(20000, int), BOX)
    assert half["box_tightness"] == pytest.approx((0.49 + 0.98 + 0.98) / 3, abs=0.01)


def _shell(n: int, lo: int, hi: int) -> np.ndarray:
    g = np.zeros((n, n, n), bool)
    g[lo:hi, lo:hi, lo:hi] = True
    g[lo + 1:hi - 1, lo + 1:hi - 1, lo + 1:hi - 1] = False
    return g


def test_surface_completeness_of_a_closed_shell_is_one_and_drops_by_the_missing_face():
    n, lo, hi = 28, 4, 24
    m = hi - lo
    shell = _shell(n, lo, hi)
    assert surface_completeness(shell) == pytest.approx(1.0)
    open_x = shell.copy()
    open_x[hi - 1, lo + 1:hi - 1, lo + 1:hi - 1] = False  # the +x face never scanned
    # +x: only the ring of the other faces' edges projects from the near half: (4m - 4) / m^2
    assert surface_completeness(open_x) == pytest.approx((4 + (4 * m - 4) / m**2) / 5)
    assert np.isnan(surface_completeness(np.zeros((n, n, n), bool)))


def test_point_density_is_vertices_per_square_metre_of_own_faces():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [5, 5, 5]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [2, 3, 4]])
    own = np.array([True, True, True, True, False])  # the third face touches a foreign vertex
    assert point_density(v, f, own) == pytest.approx(4.0)
    assert point_density(v * 0.5, f, own) == pytest.approx(16.0)


def test_roc_auc_matches_the_pairwise_definition():
    rng = np.random.default_rng(2)
    s = np.round(rng.normal(size=60), 1)  # ties included
    y = rng.random(60) < 0.4
    pairs = [(1.0 if a > b else 0.5 if a == b else 0.0) for a, b in itertools.product(s[y], s[~y])]
    assert roc_auc(s, y) == pytest.approx(np.mean(pairs))


def test_pooled_features_are_block_occupied_shares():
    g = np.zeros((1, 32, 32, 32), bool)
    g[0, :4, :4, :2] = True
    f = pooled_features(g)
    assert f.shape == (1, 512) and f[0, 0] == pytest.approx(0.5) and f[0, 1:].sum() == 0


def _grids(rng, n, p):
    return rng.random((n, 32, 32, 32)) < p


def test_domain_auc_is_chance_on_one_distribution_and_one_on_trivially_different_ones():
    rng = np.random.default_rng(3)
    same = domain_auc(_grids(rng, 30, 0.1), _grids(rng, 60, 0.1), k=5, repeats=2, seed=0)
    assert abs(same.mean - 0.5) < 0.15, same.folds
    sparse, dense = _grids(rng, 20, 0.05), _grids(rng, 60, 0.3)
    diff = domain_auc(sparse, dense, k=5, repeats=2, seed=0)
    assert diff.mean > 0.97 and diff.a_count == 20 and len(diff.folds) == 10
    again = domain_auc(sparse, dense, k=5, repeats=2, seed=0)
    assert again.folds == diff.folds  # seeded


def test_domain_auc_fits_in_the_training_span_exactly_as_in_the_full_feature_space():
    from synth.scans.domain_classifier import fit_logistic, stratified_folds

    rng = np.random.default_rng(5)
    a, b = _grids(rng, 15, 0.1), _grids(rng, 30, 0.1)
    got = domain_auc(a, b, k=3, repeats=1, seed=2).folds
    x = np.vstack([pooled_features(a), pooled_features(b)])
    y = np.r_[np.ones(15, bool), np.zeros(30, bool)]
    ref = []
    for test in stratified_folds(y, 3, np.random.default_rng(np.random.SeedSequence([2, 0]))):
        train = np.setdiff1d(np.arange(len(y)), test)
        mu, sd = x[train].mean(axis=0), x[train].std(axis=0) + 1e-6
        w, c = fit_logistic((x[train] - mu) / sd, y[train])  # all 512 features
        ref.append(roc_auc((x[test] - mu) / sd @ w + c, y[test]))
    assert np.allclose(got, ref)


def test_domain_auc_needs_two_grids_per_side():
    rng = np.random.default_rng(4)
    with pytest.raises(ValueError, match="2 grids"):
        domain_auc(_grids(rng, 1, 0.1), _grids(rng, 5, 0.1))


@pytest.mark.slow
def test_real_crops_of_scene0000_00(realdata, scene_dir):
    from synth.scans.presets import CATEGORY_SYNSETS
    from synth.scans.realism import real_crops

    tsv = realdata / "scannet" / "meta" / "scannetv2-labels.combined.tsv"
    crops, left_out = real_crops(scene_dir, tsv, set(CATEGORY_SYNSETS.values()))
    cats = [c.synset for c in crops]
    # the label map's synsets that the simulator places: 6 cabinets, 5 tables (counter, desk), ...
    assert len(crops) == 18 and cats.count("02933112") == 6 and cats.count("04379243") == 5
    assert {"microwave", "stool"} <= {r["label"] for r in left_out}
    for c in crops:
        st = c.stats
        assert c.occupancy.shape == (32, 32, 32) and c.occupancy.any()
        assert 0 < st["occupied_share"] < 1 and 0 < st["surface_completeness"] <= 1
        # the box is fitted to the instance's own points: they span most of it (outliers stretch it)
        assert 0.75 < st["box_tightness"] <= 1.0
        assert 0 <= st["clutter_share"] < 1 and st["point_density"] > 100
    assert np.median([c.stats["clutter_share"] for c in crops]) > 0.15  # docs/SCANS.md: real crops are cluttered


@pytest.mark.slow
def test_cadret_synth_realism_end_to_end(realdata, protocol_cads, tmp_path, capsys):
    import json

    from cadret.cli import main

    out = tmp_path / "r.json"
    rc = main(["synth", "realism", "--cads", str(protocol_cads), "--realdata", str(realdata), "--preset", "tiny",
               "--scenes", "3", "--per-real", "2", "--seed", "5", "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "| clutter_share |" in text and "real_vs_simulated_fitted" in text
    assert "real_vs_simulated_fitted_instance_crops" in text
    rep = json.loads(out.read_text())
    assert rep["real"]["count"] == 18 and rep["simulated_fitted"]["count"] == rep["simulated_gt"]["count"] > 0
    for name, auc in rep["auc"].items():
        assert 0.0 <= auc["mean"] <= 1.0 and len(auc["folds"]) == auc["k"] * auc["repeats"], name
    for cat, n in rep["categories"].items():
        assert n["simulated"] <= 2 * n["real"], cat  # --per-real caps each category
    prof = rep["height_profile"]
    assert set(prof) == {"real", "simulated_gt", "simulated_fitted", "real_instance", "simulated_fitted_instance"}
    assert all(len(p) == 32 for p in prof.values())
    assert prof["real_instance"][0] == prof["real_instance"][-1] == 0.0  # an instance never reaches the padding
    assert main(["synth", "realism", "--cads", str(protocol_cads), "--realdata", str(tmp_path / "none")]) == 2
    assert "no ScanNet scene" in capsys.readouterr().err


def test_height_profile_is_the_mean_share_of_each_up_layer():
    from synth.scans.realism import height_profile

    a = np.zeros((4, 4, 4), bool)
    a[:, 0, :] = True  # a full floor layer
    b = np.zeros((4, 4, 4), bool)
    b[0, 3, 0] = True  # one voxel of the top layer
    assert height_profile([a, b]) == [0.5, 0.0, 0.0, round(1 / 32, 4)]


def test_instance_crop_keeps_the_instances_faces_and_drops_a_neighbour():
    """Two boxes' worth of triangles, one labelled as the instance: its crop is the part of the
    whole crop that the instance's faces make, and the neighbour's faces leave no voxel."""
    from synth.scans.crops import object_crop

    lo = BOX.box_to_world(np.array([[-0.4, -0.4, -0.4], [0.4, -0.4, -0.4], [0.0, 0.4, 0.4]]) * BOX.extents)
    hi = BOX.box_to_world(np.array([[-0.4, 0.3, 0.45], [0.4, 0.3, 0.45], [0.0, 0.45, 0.45]]) * BOX.extents)
    vertices = np.vstack([lo, hi])
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    labels = np.array([OWN] * 3 + [OTHER_L] * 3)
    own = instance_crop(vertices, faces, labels, BOX, DEFAULT_GRID, seed=0)
    whole = np.asarray(object_crop(vertices, faces, None, BOX, DEFAULT_GRID, seed=0).occupancy, bool)
    alone = np.asarray(object_crop(vertices, faces[:1], None, BOX, DEFAULT_GRID, seed=0).occupancy, bool)
    np.testing.assert_array_equal(own, alone)
    # the samples are drawn over the triangles given, so the voxels agree on all but the edges
    assert own.sum() > 0 and whole.sum() > own.sum() and (own & whole).sum() >= 0.9 * own.sum()
