"""Weakly-supervised training: type-enforced data path, objectives, metrics, a tiny real run."""

from __future__ import annotations

import copy
import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from model.data import (
    TrainingScans,
    ValidationSet,
    load_cad_database,
    read_training_scans,
    read_validation,
)
from model.encoder import Encoder, EncoderConfig, embed_numpy
from model.objectives import (
    OBJECTIVES,
    Batch,
    EmbeddingMSEObjective,
    Objective,
    TopKObjective,
    TripletObjective,
    make_objective,
)
from model.proxy import ProxyCache, ProxyConfig, combine
from model.ranking import random_baseline, retrieval_accuracy
from model.train import TrainConfig, shift_grids, train, validate


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A real tiny benchmark: 60 procedural CADs, 6 tiny-preset scenes, their proxy."""
    from cadret.cli import main

    root = tmp_path_factory.mktemp("tiny")
    assert main(["synth", "cads", "--out", str(root / "cads"), "--count", "60", "--seed", "0"]) == 0
    assert main(["synth", "scans", "--cads", str(root / "cads"), "--out", str(root / "scans"),
                 "--preset", "tiny", "--seed", "0", "--scenes", "6"]) == 0
    db = load_cad_database(root / "cads", cache_dir=root / "vox")
    scans = read_training_scans(root / "scans", "train")
    comps = ProxyCache(root / "proxy").components(scans.proxy_objects(), db.proxy_objects(), ProxyConfig())
    proxy = {s: combine(comps, ProxyConfig(), s) for s in ("combined", "geometric", "perceptual")}
    return root, db, scans, proxy


def _fixed_loss(encoder, scans, db, proxy, objective, batch=8):
    """Mean objective over fixed batches of the training set, fixed noise.

    Batch statistics (train-mode BatchNorm) as during training, so the untrained network's
    initial running statistics do not distort the comparison.
    """
    positives = proxy[objective.source].argmax(axis=1)
    gen = torch.Generator().manual_seed(123)
    encoder.train()
    losses = []
    with torch.no_grad():
        for start in range(0, len(scans) - batch + 1, batch):
            rows = np.arange(start, start + batch)
            cads = positives[rows]
            x = torch.from_numpy(np.concatenate([scans.occupancy[rows], db.occupancy[cads]])).float()
            s = torch.from_numpy(np.concatenate([scans.scale[rows], db.scale[cads]]))
            emb = encoder(x, s)
            p = torch.from_numpy(proxy[objective.source][rows][:, cads])
            b = Batch(torch.from_numpy(cads), p, gen)
            losses.append(float(objective.loss(emb[:batch], emb[batch:], b)))
    return float(np.mean(losses))


@pytest.mark.slow
def test_training_reduces_the_loss_on_cpu(tiny):
    _, db, scans, proxy = tiny
    cfg = TrainConfig(batch_size=8, epochs=10, num_samples=200, device="cpu", lr=1e-3, seed=0)
    objective = TopKObjective(k=3, num_samples=400)
    torch.manual_seed(cfg.seed)
    before = _fixed_loss(Encoder(EncoderConfig("fast")), scans, db, proxy, objective)
    result = train(scans, db, proxy, cfg, objective=objective, progress=False)
    after = _fixed_loss(result.encoder, scans, db, proxy, objective)
    assert next(result.encoder.parameters()).device.type == "cpu"
    assert after < before - 0.01, (before, after)
    assert result.record["steps"] == cfg.epochs * (len(scans) // cfg.batch_size)
    assert len(result.history["loss"]) == result.record["steps"]
    assert all(math.isfinite(v) for v in result.history["loss"])


def test_training_is_reproducible(tiny):
    _, db, scans, proxy = tiny
    cfg = TrainConfig(batch_size=8, epochs=1, num_samples=100, device="cpu")
    scans = scans.subset(np.arange(16))
    proxy = {s: p[:16] for s, p in proxy.items()}
    a = train(scans, db, proxy, cfg, progress=False).history["loss"]
    b = train(scans, db, proxy, cfg, progress=False).history["loss"]
    assert a == b


@pytest.mark.slow
def test_validation_metrics_and_baselines_in_record(tiny):
    root, db, scans, proxy = tiny
    val = read_validation(root / "scans", db, "val")
    cfg = TrainConfig(batch_size=8, epochs=2, num_samples=100, device="cpu", val_every=1)
    seen = []
    result = train(scans, db, proxy, cfg, validation=val, progress=False,
                   on_validation=lambda enc, m: seen.append(m))
    rec = result.record
    assert rec["baselines"]["random"]["top1"] == pytest.approx(
        np.mean((val.gt >= 0).sum(1) / len(db)))
    # the recorded metrics equal a naive recount from the same networks' embeddings
    torch.manual_seed(cfg.seed)
    untrained = Encoder(EncoderConfig("fast"))  # train() seeds and builds its encoder this way
    assert rec["baselines"]["untrained"] == _naive_topk(untrained, val, db)
    assert rec["final_val"] == _naive_topk(result.encoder, val, db)
    assert rec["final_val"] == seen[-1] and len(seen) == 2 == len(result.history["top1"])


def _naive_topk(encoder, val, db) -> dict[str, float]:
    """Top-1 / Top-5 of the encoder on `val` by a per-query loop (cosine, ties to the lower row)."""
    q = embed_numpy(encoder, val.scans.occupancy, val.scans.scale, 16, "cpu")
    c = embed_numpy(encoder, db.occupancy, db.scale, 16, "cpu")
    out = {}
    for k in (1, 5):
        hits = []
        for i in range(len(q)):
            scores = [float(np.dot(q[i], c[j])) for j in range(len(c))]
            best = sorted(range(len(c)), key=lambda j: (-scores[j], j))[:k]
            hits.append(bool(set(best) & {int(g) for g in val.gt[i] if g >= 0}))
        out[f"top{k}"] = float(np.mean(hits))
    return out


def test_validate_finds_database_cads_queried_as_themselves(tiny):
    _, db, _, _ = tiny
    rows = np.arange(0, len(db), 3)
    crops = TrainingScans(
        occupancy=db.occupancy[rows], mask=np.ones_like(db.occupancy[rows]), scale=db.scale[rows],
        category=np.asarray(db.categories)[rows], object_key=np.array([f"cad:{r}" for r in rows]),
    )
    torch.manual_seed(0)
    encoder = Encoder(EncoderConfig("fast"))  # any network embeds a CAD and its copy alike
    gt = np.full((len(rows), 3), -1)
    gt[:, 0] = rows
    assert validate(encoder, ValidationSet(crops, gt), db, torch.device("cpu")) == {"top1": 1.0, "top5": 1.0}
    gt[:, 0] = (rows + 1) % len(db)  # a neighbour's row: the exact copy ranks first, never it
    assert validate(encoder, ValidationSet(crops, gt), db, torch.device("cpu"))["top1"] == 0.0


@dataclasses.dataclass(frozen=True, eq=False)
class _ScansWithTruth(TrainingScans):
    cad_ids: tuple = ()


def test_train_rejects_anything_carrying_ground_truth(tiny):
    _, db, scans, proxy = tiny
    cfg = TrainConfig(batch_size=8, epochs=1, num_samples=10, device="cpu")
    fields = {f.name: getattr(scans, f.name) for f in dataclasses.fields(TrainingScans)}
    with pytest.raises(TypeError, match="TrainingScans"):
        train(_ScansWithTruth(**fields, cad_ids=("03001627/x",) * len(scans)), db, proxy, cfg)
    with pytest.raises(TypeError, match="TrainingScans"):
        train(fields | {"cad_ids": []}, db, proxy, cfg)
    smuggled = TrainingScans(**fields)
    object.__setattr__(smuggled, "ground_truth", {"k": ["03001627/x"]})
    with pytest.raises(TypeError, match="ground_truth"):
        train(smuggled, db, proxy, cfg)
    with pytest.raises(ValueError, match="proxy"):
        train(scans, db, {"combined": proxy["combined"][:, :5]}, cfg)


def test_shift_grids_moves_and_zero_fills():
    g = torch.zeros(1, 8, 8, 8)
    g[0, 0, 3, 7] = 1
    g[0, 4, 4, 4] = 1
    out = shift_grids(g, (1, -2, 1))
    # (4, 4, 4) moves to (5, 2, 5); (0, 3, 7) would reach z = 8 and leaves the grid (no wrap)
    assert out[0, 5, 2, 5].item() == 1 and out.sum().item() == 1
    np.testing.assert_array_equal(shift_grids(g, (0, 0, 0)).numpy(), g.numpy())
    back = shift_grids(shift_grids(g, (1, 1, 1)), (-1, -1, -1))
    assert back[0, 4, 4, 4].item() == 1


def test_retrieval_accuracy_matches_naive_and_random_baseline():
    rng = np.random.default_rng(0)
    scores = rng.random((40, 30))
    gt = np.full((40, 3), -1)
    for q in range(40):
        g = rng.integers(1, 4)
        gt[q, :g] = rng.choice(30, g, replace=False)
    acc = retrieval_accuracy(scores, gt)
    for k in (1, 5):
        naive = np.mean([len(set(np.argsort(-scores[q])[:k]) & set(gt[q][gt[q] >= 0])) > 0
                         for q in range(40)])
        assert acc[f"top{k}"] == pytest.approx(naive)
    # the analytic random baseline matches a simulation
    base = random_baseline(gt, 30)
    sims = [retrieval_accuracy(rng.random((40, 30)), gt)["top5"] for _ in range(300)]
    assert base["top5"] == pytest.approx(np.mean(sims), abs=0.02)


@pytest.mark.parametrize("name", OBJECTIVES)
def test_objectives_give_finite_gradients(name):
    obj = make_objective(name, k=2, num_samples=50)
    assert isinstance(obj, Objective)
    torch.manual_seed(0)
    s = torch.nn.functional.normalize(torch.randn(6, 8, requires_grad=True), dim=1)
    c = torch.nn.functional.normalize(torch.randn(6, 8), dim=1)
    p = torch.rand(6, 6)
    batch = Batch(torch.tensor([0, 1, 2, 2, 3, 4]), p, torch.Generator().manual_seed(0))
    loss = obj.loss(s, c, batch)
    loss.backward()
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert json.dumps(obj.describe())


def test_triplet_and_mse_behave():
    e = torch.eye(4)
    batch = Batch(torch.arange(4), torch.eye(4), None)
    assert TripletObjective(margin=0.5).loss(e, e, batch).item() == 0.0  # positives win by 1
    assert EmbeddingMSEObjective().loss(e, e, batch).item() == pytest.approx(0.0)
    # a duplicate of the positive is not a negative
    dup = Batch(torch.tensor([0, 0, 2, 3]), torch.eye(4), None)
    c = e.clone()
    c[1] = e[0]
    assert TripletObjective(margin=0.5).loss(e[[0, 0, 2, 3]], c[[0, 1, 2, 3]], dup).item() == 0.0
    with pytest.raises(ValueError, match="source"):
        TopKObjective(source="truth")


def test_train_config_validates():
    with pytest.raises(ValueError, match="batch_size"):
        TrainConfig(batch_size=1)
    with pytest.raises(ValueError, match="lr"):
        TrainConfig(lr=float("nan"))
    with pytest.raises(ValueError, match="k"):
        TrainConfig(batch_size=4, k=5)


@pytest.mark.slow
def test_cli_train_writes_a_loadable_checkpoint_with_record(tiny, capsys):
    from cadret.cli import main
    from model.checkpoint import load_checkpoint

    root, db, _, _ = tiny
    out = root / "ckpt"
    rc = main(["train", "--cads", str(root / "cads"), "--scans", str(root / "scans"),
               "--voxel-cache", str(root / "vox"), "--proxy-cache", str(root / "proxy"),
               "--out", str(out), "--epochs", "1", "--batch-size", "8", "--num-samples", "50",
               "--device", "cpu"])
    assert rc == 0
    loaded = load_checkpoint(out)
    rec = loaded.record
    assert rec["command"].startswith("cadret train") and rec["epochs"] == 1
    assert rec["data"]["scans_seed"] == 0 and rec["database_cads"] == len(db)
    assert {"random", "untrained"} <= set(rec["baselines"]) and "top1" in rec["final_val"]
    assert (out / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the per-step losses are kept, so curves.png can be redrawn from record.json alone
    assert len(rec["history"]["loss"]) == len(rec["history"]["step"]) == rec["steps"] > 0
    # the folder holds the run's state: --resume with more epochs continues it, and the
    # continued record counts the steps of both parts
    assert (out / "training_state.pt").is_file()
    rc = main(["train", "--cads", str(root / "cads"), "--scans", str(root / "scans"),
               "--voxel-cache", str(root / "vox"), "--proxy-cache", str(root / "proxy"),
               "--resume", str(out), "--epochs", "2", "--batch-size", "8", "--num-samples", "50",
               "--device", "cpu"])
    assert rc == 0
    resumed = load_checkpoint(out).record
    assert resumed["steps"] == 2 * rec["steps"] == len(resumed["history"]["loss"])
    # --embed-dim sizes the embedding; a resumed run must keep it
    small = root / "ckpt16"
    args = ["train", "--cads", str(root / "cads"), "--scans", str(root / "scans"), "--voxel-cache",
            str(root / "vox"), "--proxy-cache", str(root / "proxy"), "--epochs", "1", "--batch-size", "8",
            "--num-samples", "50", "--device", "cpu"]
    assert main([*args, "--out", str(small), "--embed-dim", "16"]) == 0
    assert load_checkpoint(small).encoder.config.embed_dim == 16
    assert main([*args[:-6], "--resume", str(small), "--epochs", "2", "--batch-size", "8", "--num-samples", "50",
                 "--device", "cpu"]) == 2
    assert "embed_dim (16 -> 128)" in capsys.readouterr().err
    # --ema reaches the saved checkpoint's record
    averaged = root / "ckpt_ema"
    assert main([*args, "--out", str(averaged), "--ema", "0.9"]) == 0
    assert load_checkpoint(averaged).record["train_config"]["ema"] == 0.9
    # --refit reads the --refit-scans crops and names them in the record; alone it is refused
    from synth.scans.repredict import repredict_scans

    repredict_scans(root / "scans", root / "fit_cli", splits=("train",), boxes="fitted", heading="nearest")
    refitted = root / "ckpt_refit"
    assert main([*args, "--out", str(refitted), "--refit", "0.5", "--refit-scans", str(root / "fit_cli")]) == 0
    rec = load_checkpoint(refitted).record
    assert rec["train_config"]["refit"] == 0.5 and rec["data"]["refit_scans"] == str(root / "fit_cli")
    with pytest.raises(SystemExit, match="--refit needs --refit-scans"):
        main([*args, "--out", str(root / "ckpt_x"), "--refit", "0.5"])
    # --proxy-size-tau: the teacher times the real-size agreement, named in the record; < 0 refused
    sized = root / "ckpt_size"
    assert main([*args, "--out", str(sized), "--proxy-size-tau", "2.0"]) == 0
    assert load_checkpoint(sized).record["proxy"]["size_tau"] == 2.0
    assert "size_tau" not in load_checkpoint(small).record["proxy"]
    with pytest.raises(SystemExit, match="proxy-size-tau must be > 0"):
        main([*args, "--out", str(root / "ckpt_y"), "--proxy-size-tau", "-1"])


def test_random_thinning_drops_voxels_of_each_grid_keeps_one_and_is_seeded():
    import numpy as np
    import torch

    from model.train import random_thinning

    grids = torch.zeros((3, 8, 8, 8))
    grids[0] = 1.0
    grids[1, 0, 0, 0] = 1.0  # a single voxel: never thinned away
    before = grids.clone()
    a = random_thinning(grids, np.random.default_rng(5), 0.9)
    b = random_thinning(grids, np.random.default_rng(5), 0.9)
    assert torch.equal(a, b) and torch.equal(grids, before)  # seeded, input untouched
    assert torch.all(a <= grids)  # only drops
    assert 0 < a[0].sum() < 512 and a[1].sum() == 1 and a[2].sum() == 0
    rng = np.random.default_rng(0)
    assert random_thinning(grids, rng, 0.0) is grids and rng.random() == np.random.default_rng(0).random()


def _weights(encoder) -> dict:
    return {k: v.clone() for k, v in encoder.state_dict().items()}


@pytest.mark.parametrize("extra", [{}, {"bank_every": 2, "bank_samples": 20, "thin": 0.5},
                                   {"flip": 0.5, "partial": 0.5, "objective": "listwise", "neighbours": 2},
                                   {"objective": "listwise", "neighbours": 2, "mine": 3, "mine_every": 3},
                                   {"objective": "listwise", "neighbours": 2, "ema": 0.6},
                                   {"objective": "listwise", "neighbours": 2, "views": 0.5, "flip": 0.5},
                                   {"objective": "listwise", "neighbours": 2, "dropout": 0.5}])
def test_resumed_training_continues_exactly(tiny, extra):
    """Stopping after 5 steps and resuming to 7 gives the weights, losses and bank of 7 straight
    steps (the stop falls inside the second epoch: the saved batch order is used)."""
    _, db, scans, proxy = tiny
    assert len(scans) // 4 == 4  # 4 steps an epoch
    cfg = TrainConfig(batch_size=4, k=2, epochs=2, num_samples=50, device="cpu", max_steps=7, **extra)
    straight = train(scans, db, proxy, cfg, progress=False)
    first = train(scans, db, proxy, dataclasses.replace(cfg, max_steps=5), progress=False)
    assert first.state["epoch"] == 2 and first.state["next_batch"] == 1
    resumed = train(scans, db, proxy, cfg, progress=False, resume=first.state)
    assert resumed.record["steps"] == 7
    assert resumed.history["loss"] == straight.history["loss"]
    a, b = _weights(straight.encoder), _weights(resumed.encoder)
    assert all(torch.equal(a[k], b[k]) for k in a)
    if extra.get("bank_every"):
        assert torch.equal(straight.state["bank"], resumed.state["bank"])
    if extra.get("mine"):  # re-embedded at step 6: the resumed run refreshed it as the straight one
        assert torch.equal(straight.state["cad_bank"], resumed.state["cad_bank"])
    with pytest.raises(ValueError, match="lr"):
        train(scans, db, proxy, dataclasses.replace(cfg, lr=1e-2), progress=False, resume=first.state)


def test_views_term_reads_the_batch_cads_own_views_and_scores_their_cross_entropy(tiny):
    """``view_rows`` gives, for CADs drawn from the batch, exactly one of their partial views
    (``geometry.visibility.partial_views`` of the shell, unpacked); ``view_loss`` is the mean
    cross-entropy of cosine / temperature against the own CAD (a numpy reference); training with
    the term changes the run, off leaves it as it was."""
    from geometry.overlap import surface_shell
    from geometry.visibility import partial_views
    from model.train import database_views, view_loss, view_rows

    _, db, scans, proxy = tiny
    views = database_views(db)
    cads = np.array([7, 3, 11, 5, 0])
    pos, grids = view_rows(views, cads, np.random.default_rng(0), 3, db.occupancy.shape[-1])
    assert len(pos) == 3 == len(set(pos.tolist())) and grids.dtype == bool
    for p, g in zip(pos, grids, strict=True):
        own = partial_views(surface_shell(db.occupancy[cads[p]]))
        assert any(np.array_equal(g, v) for v in own)
    rng = np.random.default_rng(1)
    v, c = rng.normal(size=(3, 8)), rng.normal(size=(5, 8))
    logits = v @ c.T / 0.05
    want = np.mean([np.log(np.exp(row - row.max()).sum()) + row.max() - row[t] for row, t in zip(logits, pos, strict=True)])
    got = view_loss(torch.from_numpy(v), torch.from_numpy(c), torch.from_numpy(pos), 0.05)
    assert math.isclose(float(got), want, rel_tol=1e-9)
    cfg = TrainConfig(batch_size=4, k=2, epochs=1, num_samples=50, device="cpu", objective="listwise",
                      neighbours=2, max_steps=2)
    plain = train(scans, db, proxy, cfg, progress=False)
    assert train(scans, db, proxy, dataclasses.replace(cfg, views=0.0), progress=False).history["loss"] == plain.history["loss"]
    with_views = train(scans, db, proxy, dataclasses.replace(cfg, views=0.5), progress=False)
    assert with_views.history["loss"][0] > plain.history["loss"][0]  # the same first batch plus a positive term
    with pytest.raises(ValueError, match="views"):
        TrainConfig(views=-1.0)
    with pytest.raises(ValueError, match="views"):
        train(scans, db, proxy, dataclasses.replace(cfg, views=0.5, bank_every=2), progress=False)


def test_dropout_zeroes_head_features_in_training_only_and_changes_the_run(tiny):
    """``dropout`` zeroes features before the head (and rescales the kept ones) in train mode;
    in eval mode, as served, the encoder is the same function with or without it; training with
    it is seeded (two runs agree) and differs from training without it."""
    from model.encoder import Encoder, EncoderConfig

    _, db, scans, proxy = tiny
    torch.manual_seed(0)
    enc = Encoder(EncoderConfig("fast", resolution=db.occupancy.shape[-1]))
    x = torch.from_numpy(db.occupancy[:4].astype(np.float32))
    s = torch.from_numpy(db.scale[:4].astype(np.float32))
    enc.eval()
    plain = enc(x, s)
    enc.feature_dropout = 0.5
    assert torch.equal(enc(x, s), plain)  # eval mode: untouched
    seen = []
    enc.head.register_forward_hook(lambda m, inp, out: seen.append(inp[0].detach().clone()))
    enc.train()
    enc(x, s)
    enc.feature_dropout = 0.0
    enc(x, s)
    dropped, kept = seen
    zero = dropped == 0
    assert 0.3 < float((zero & (kept != 0)).float().sum() / (kept != 0).float().sum()) < 0.7
    assert torch.allclose(dropped[~zero], 2.0 * kept[~zero])  # the kept ones scaled by 1 / (1 - p)
    cfg = TrainConfig(batch_size=4, k=2, epochs=1, num_samples=50, device="cpu", objective="listwise",
                      neighbours=2, max_steps=3)
    base = train(scans, db, proxy, cfg, progress=False)
    a = train(scans, db, proxy, dataclasses.replace(cfg, dropout=0.3), progress=False)
    b = train(scans, db, proxy, dataclasses.replace(cfg, dropout=0.3), progress=False)
    assert a.history["loss"] == b.history["loss"] != base.history["loss"]
    assert a.encoder.training is False
    with pytest.raises(ValueError, match="dropout"):
        TrainConfig(dropout=1.0)


def test_ema_returns_the_running_then_exponential_average_and_leaves_training_alone(tiny):
    """With ``ema`` 0.5 the returned encoder after 3 steps is w1/4 + w2/4 + w3/2 of the live
    weights w_t after step t (a mean while 1/t > 1 - decay, then the exponential average), and
    the losses are those of the same run without it."""
    _, db, scans, proxy = tiny
    cfg = TrainConfig(batch_size=4, k=2, epochs=1, num_samples=50, device="cpu", objective="listwise",
                      neighbours=2)
    live = [_weights(train(scans, db, proxy, dataclasses.replace(cfg, max_steps=t), progress=False).encoder)
            for t in (1, 2, 3)]
    plain = train(scans, db, proxy, dataclasses.replace(cfg, max_steps=3), progress=False)
    averaged = train(scans, db, proxy, dataclasses.replace(cfg, max_steps=3, ema=0.5), progress=False)
    assert averaged.history["loss"] == plain.history["loss"]
    assert all(torch.equal(v, plain.state["encoder"][k]) for k, v in averaged.state["encoder"].items())
    got = _weights(averaged.encoder)
    for name, value in got.items():
        if value.dtype.is_floating_point:
            want = 0.25 * live[0][name] + 0.25 * live[1][name] + 0.5 * live[2][name]
            assert torch.allclose(value, want, atol=1e-6), name
        else:
            assert torch.equal(value, live[2][name])
    assert not all(torch.equal(got[k], live[2][k]) for k in got)
    with pytest.raises(ValueError, match="ema"):
        TrainConfig(ema=1.0)


def test_resumed_cosine_run_continues_exactly_and_keeps_its_length(tiny):
    """A cosine schedule spans the run's length: a run saved after its first epoch (its
    validation) and resumed gives the 7 straight steps' weights; changing the length is refused."""
    root, db, scans, proxy = tiny
    val = read_validation(root / "scans", db, "val")
    cfg = TrainConfig(batch_size=4, k=2, epochs=2, num_samples=50, device="cpu", max_steps=7,
                      schedule="cosine", warmup=2)
    states = []
    # a deep copy, as saving it to disk makes one (the optimiser's tensors keep changing)
    straight = train(scans, db, proxy, cfg, validation=val, progress=False,
                     on_state=lambda state: states.append(copy.deepcopy(state)))
    assert states[0]["step"] == 4 and states[0]["epoch"] == 2
    resumed = train(scans, db, proxy, cfg, validation=val, progress=False, resume=states[0])
    assert resumed.history["loss"] == straight.history["loss"]
    a, b = _weights(straight.encoder), _weights(resumed.encoder)
    assert all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(ValueError, match="max_steps"):
        train(scans, db, proxy, dataclasses.replace(cfg, max_steps=6), progress=False, resume=states[0])


def test_bank_step_scores_every_cad_with_the_batch_cads_live():
    """The whole-database batch: the batch's CADs carry gradient and replace their bank rows; the
    others come from the bank without gradient; the target is the scans' full P rows."""
    from model.train import _against_bank

    torch.manual_seed(0)
    bank = torch.nn.functional.normalize(torch.randn(10, 4), dim=1)
    before = bank.clone()
    live = torch.nn.functional.normalize(torch.randn(3, 4), dim=1).requires_grad_(True)
    rows = torch.tensor([7, 2, 5])
    full_p = torch.rand(2, 10)
    cads, batch = _against_bank(live, Batch(rows, full_p[:, rows], None), bank, full_p)
    assert cads.shape == (10, 4) and torch.equal(batch.proxy, full_p)
    assert torch.equal(batch.cad_rows, torch.arange(10))
    others = [i for i in range(10) if i not in (7, 2, 5)]
    assert torch.equal(cads[others], before[others]) and torch.equal(cads[rows], live)
    assert torch.equal(bank[rows], live.detach())  # the bank keeps the fresh embeddings
    cads.sum().backward()
    assert torch.equal(live.grad, torch.ones(3, 4))


def test_listwise_objective_is_the_cross_entropy_of_the_two_softmaxes():
    from model.objectives import ListwiseObjective

    torch.manual_seed(0)
    s = torch.nn.functional.normalize(torch.randn(3, 5), dim=1)
    c = torch.nn.functional.normalize(torch.randn(4, 5), dim=1)
    p = torch.rand(3, 4)
    obj = ListwiseObjective(temperature=0.1, target_temperature=0.05)
    got = obj.loss(s, c, Batch(torch.arange(4), p, None))
    sim = (s @ c.T).numpy() / 0.1
    t = np.exp(p.numpy() / 0.05)
    t /= t.sum(1, keepdims=True)
    log_q = sim - np.log(np.exp(sim).sum(1, keepdims=True))
    assert float(got) == pytest.approx(float(-(t * log_q).sum(1).mean()), rel=1e-5)
    # the minimum is reached where the student's softmax equals the target's
    assert obj.loss(s, c, Batch(torch.arange(4), p, None)) > -(t * np.log(t)).sum(1).mean() - 1e-6


def test_learning_rate_warms_up_then_decays_along_a_cosine():
    from model.train import learning_rate

    cfg = TrainConfig(lr=1e-3, warmup=4, schedule="cosine")
    lrs = [learning_rate(cfg, step, 20) for step in range(20)]
    np.testing.assert_allclose(lrs[:4], [2.5e-4, 5e-4, 7.5e-4, 1e-3])
    assert lrs[4] == pytest.approx(1e-3)  # the decay starts from the peak
    assert lrs[12] == pytest.approx(1e-3 * 0.5 * (1 + math.cos(math.pi * 8 / 16)))
    assert all(a > b for a, b in zip(lrs[4:], lrs[5:], strict=False))  # strictly falling after the warm-up
    assert lrs[-1] < 0.01 * 1e-3
    assert [learning_rate(TrainConfig(lr=3e-4), s, 20) for s in (0, 19)] == [3e-4, 3e-4]
    with pytest.raises(ValueError, match="schedule"):
        TrainConfig(schedule="linear")
    with pytest.raises(ValueError, match="flip"):
        TrainConfig(flip=1.5)
    with pytest.raises(ValueError, match="temperature"):
        TrainConfig(temperature=0.0)


def test_random_flip_mirrors_the_whole_batch_in_x_or_nothing():
    from model.train import random_flip

    grids = torch.zeros(3, 8, 8, 8)
    grids[0, 1, 2, 3] = grids[2, 6, 0, 7] = 1.0
    seen = set()
    for seed in range(20):
        out = random_flip(grids, np.random.default_rng(seed), 0.5)
        flipped = bool(out[0, 6, 2, 3])  # x -> R - 1 - x, y and z kept
        seen.add(flipped)
        expected = grids.flip(1) if flipped else grids
        assert torch.equal(out, expected)
    assert seen == {True, False}
    rng = np.random.default_rng(0)
    assert random_flip(grids, rng, 0.0) is grids and rng.random() == np.random.default_rng(0).random()


def test_random_partial_cuts_the_back_or_the_bottom_and_keeps_every_grid():
    from model.train import random_partial

    r = 20
    solid = torch.ones(200, r, r, r)
    out = random_partial(solid, np.random.default_rng(1), 1.0)
    kept_z = out.sum(dim=(1, 2))  # (B, z): a back cut empties the last z slices, whole
    kept_y = out.sum(dim=(1, 3))  # (B, y): a bottom cut empties the first y slices
    back = kept_z[:, -1] == 0
    bottom = kept_y[:, 0] == 0
    assert torch.all(back ^ bottom)  # every grid lost exactly one of the two
    assert 60 < int(back.sum()) < 140
    for i in range(len(out)):
        lost = int((kept_z[i] == 0).sum() if back[i] else (kept_y[i] == 0).sum())
        assert 2 <= lost <= 8  # 10% to 40% of 20 voxels
        assert out[i].sum() == r**3 - lost * r * r
    tiny = torch.zeros(1, r, r, r)
    tiny[0, 5, 0, 5] = 1.0  # a grid only at its bottom stays whole when the bottom is cut
    outs = [random_partial(tiny, np.random.default_rng(s), 1.0) for s in range(10)]
    assert all(o.sum() == 1 for o in outs)
    rng = np.random.default_rng(0)
    assert random_partial(solid, rng, 0.0) is solid and rng.random() == np.random.default_rng(0).random()


def test_refit_swaps_the_picked_scans_for_their_other_box_and_leaves_the_cads():
    from model.train import refit_scans

    r, b, m = 8, 40, 5
    rng = np.random.default_rng(3)
    own = TrainingScans(rng.random((b, r, r, r)) < 0.3, np.ones((b, r, r, r), bool),
                        rng.random((b, 3)).astype(np.float32), np.array(["c"] * b),
                        np.array([f"s:{i}" for i in range(b)]))
    other = dataclasses.replace(own, occupancy=rng.random((b, r, r, r)) < 0.3,
                                scale=rng.random((b, 3)).astype(np.float32))
    rows = rng.permutation(b)[:16]
    grids = torch.cat([torch.from_numpy(own.occupancy[rows]).float(), torch.rand(m, r, r, r)])
    scale = torch.cat([torch.from_numpy(own.scale[rows]), torch.rand(m, 3)])
    all_g, all_s = refit_scans(grids, scale, other, rows, np.random.default_rng(0), 1.0)
    assert torch.equal(all_g[:16], torch.from_numpy(other.occupancy[rows]).float())
    assert torch.equal(all_s[:16], torch.from_numpy(other.scale[rows]))
    assert torch.equal(all_g[16:], grids[16:]) and torch.equal(all_s[16:], scale[16:])
    half_g, _ = refit_scans(grids, scale, other, rows, np.random.default_rng(0), 0.5)
    swapped = [torch.equal(half_g[i], all_g[i]) for i in range(16)]
    kept = [torch.equal(half_g[i], grids[i]) for i in range(16)]
    assert all(a != k for a, k in zip(swapped, kept, strict=True)) and 3 <= sum(swapped) <= 13
    assert not torch.equal(grids[:16], all_g[:16])  # the input is not changed in place
    rng = np.random.default_rng(0)
    assert refit_scans(grids, scale, other, rows, rng, 0.0)[0] is grids
    assert rng.random() == np.random.default_rng(0).random()


def test_training_on_refitted_boxes_reads_their_crops_with_the_proxy_of_the_own_box(tiny, tmp_path):
    """With ``refit`` 1 and no other random draw, the first epoch's losses are those of training
    on the refitted crops themselves with the proxy of the original boxes: the scans the network
    sees are the refitted ones, the teacher's rows are not."""
    from synth.scans.repredict import repredict_scans

    root, db, scans, proxy = tiny
    repredict_scans(root / "scans", tmp_path / "fit", splits=("train",), boxes="fitted", heading="nearest")
    fit = read_training_scans(tmp_path / "fit", "train")
    assert np.array_equal(fit.object_key, scans.object_key) and not np.array_equal(fit.occupancy, scans.occupancy)
    cfg = TrainConfig(batch_size=4, k=2, epochs=1, device="cpu", objective="listwise", neighbours=2,
                      max_shift=0, max_steps=4)
    refitted = train(scans, db, proxy, dataclasses.replace(cfg, refit=1.0), progress=False, refit=fit)
    direct = train(fit, db, proxy, cfg, progress=False)
    plain = train(scans, db, proxy, cfg, progress=False)
    assert refitted.history["loss"] == direct.history["loss"] != plain.history["loss"]
    assert refitted.record["train_config"]["refit"] == 1.0
    with pytest.raises(ValueError, match="needs the `refit` crops"):
        train(scans, db, proxy, dataclasses.replace(cfg, refit=0.5), progress=False)
    with pytest.raises(ValueError, match="objects in their order"):
        train(scans, db, proxy, dataclasses.replace(cfg, refit=0.5), progress=False, refit=fit.subset(np.arange(len(fit))[::-1]))
    with pytest.raises(ValueError, match="refit"):
        TrainConfig(refit=1.5)


def test_wide_encoder_is_the_fast_one_with_more_channels():
    fast, wide = Encoder(EncoderConfig("fast")), Encoder(EncoderConfig("wide"))
    assert wide.num_parameters() > 1.5 * fast.num_parameters()
    out = embed_numpy(wide.eval(), np.zeros((2, 32, 32, 32), bool) | (np.arange(32) == 5)[None, :, None, None],
                      np.full((2, 3), 3 ** -0.5, np.float32))
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-5)


def test_proxy_weights_reach_the_combined_proxy():
    """`--proxy-weights` sets the combined proxy's weights (the components and their cache key
    are unchanged: only ``combine`` reads them)."""
    import argparse

    from model import commands
    from model.proxy import combine

    parser = argparse.ArgumentParser()
    commands.register(parser.add_subparsers())
    base = ["train", "--cads", "c", "--scans", "s", "--out", "o"]
    assert commands._proxy_config(parser.parse_args(base)).weight_percep == 0.7
    config = commands._proxy_config(parser.parse_args(base + ["--proxy-weights", "0.3", "0.7"]))
    assert (config.weight_percep, config.weight_geo) == (0.3, 0.7)
    comps = {"perceptual": np.array([[1.0, 0.0]]), "geometric": np.array([[0.0, 1.0]])}
    np.testing.assert_allclose(combine(comps, config), [[0.3, 0.7]])


def test_embedding_mse_trains_on_proxy_neighbour_batches_and_triplet_refuses_them(tiny):
    from model.train import _batch, _positives

    _, db, scans, proxy = tiny
    sim = proxy["combined"]
    positives = _positives(sim, 3)  # (N, 3): each scan's proxy top-3, best first
    rows = np.arange(4)
    _, _, batch = _batch(scans, db, sim, positives, rows, torch.device("cpu"), torch.Generator())
    m = batch.proxy.shape[1]
    assert 4 <= m <= 12 and len(set(batch.cad_rows.tolist())) == m
    np.testing.assert_array_equal(batch.proxy.numpy(), sim[rows][:, batch.cad_rows.numpy()])
    # the MSE regresses the (B, M) cosines onto exactly that block of P
    scan_emb = torch.nn.functional.normalize(torch.randn(4, 8), dim=1)
    cad_emb = torch.nn.functional.normalize(torch.randn(m, 8), dim=1)
    want = ((scan_emb @ cad_emb.T - batch.proxy) ** 2).mean()
    assert torch.isclose(EmbeddingMSEObjective().loss(scan_emb, cad_emb, batch), want)
    cfg = TrainConfig(batch_size=8, epochs=1, max_steps=2, device="cpu", seed=0, objective="mse", neighbours=3)
    result = train(scans, db, proxy, cfg, encoder_config=EncoderConfig("fast"), progress=False)
    assert len(result.history["loss"]) == 2 and all(np.isfinite(result.history["loss"]))
    with pytest.raises(ValueError, match="neighbours"):
        train(scans, db, proxy, dataclasses.replace(cfg, objective="triplet"), progress=False)


def test_mined_rows_are_the_students_own_best_cads_and_join_the_batch(tiny):
    """Mining returns, per scan, the CADs of highest cosine by a plain argsort of the eval-mode
    embeddings, and the batch then holds the proxy neighbours and those, each CAD once."""
    from model.train import _batch, _positives, mined_rows

    _, db, scans, proxy = tiny
    torch.manual_seed(3)
    encoder = Encoder(EncoderConfig("fast"))
    encoder.train()
    rows = np.array([0, 2, 5])
    bank = torch.from_numpy(embed_numpy(encoder, db.occupancy, db.scale, device="cpu"))
    got = mined_rows(encoder, scans, rows, bank, 4, torch.device("cpu"))
    assert encoder.training  # the mode is restored
    emb = embed_numpy(encoder, scans.occupancy[rows], scans.scale[rows], device="cpu")
    cos = emb @ bank.numpy().T
    want = np.argsort(-cos, axis=1, kind="stable")[:, :4]
    np.testing.assert_array_equal(np.sort(got, axis=1), np.sort(want, axis=1))
    assert np.all(np.take_along_axis(cos, got, 1)[:, :-1] >= np.take_along_axis(cos, got, 1)[:, 1:])
    positives = _positives(proxy["combined"], 2)
    _, _, batch = _batch(scans, db, proxy["combined"], positives, rows, torch.device("cpu"),
                         torch.Generator(), mined=got)
    cads = batch.cad_rows.numpy()
    assert len(set(cads.tolist())) == len(cads)
    assert set(cads.tolist()) == set(positives[rows].ravel().tolist()) | set(got.ravel().tolist())
    np.testing.assert_array_equal(batch.proxy.numpy(), proxy["combined"][rows][:, cads])
    with pytest.raises(ValueError, match="mine"):
        train(scans, db, proxy, TrainConfig(batch_size=4, k=2, device="cpu", mine=len(db) + 1,
                                            objective="listwise"), progress=False)
