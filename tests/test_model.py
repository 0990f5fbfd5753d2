"""STC-GAN / C-GAN: differentiable FK, network shapes, training, resume, checkpoints, generation.

Over 400 lines: the tests share one built data set and a trained run (module-scoped fixtures,
the expensive part), which pytest can only share within one file."""

from __future__ import annotations

import csv

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

torch = pytest.importorskip("torch")

from train_settings import TINY  # noqa: E402

from animgan.adapters import bvh  # noqa: E402
from animgan.cli import main  # noqa: E402
from animgan.core import skeleton as sk  # noqa: E402
from animgan.formats import bvh as bvh_format  # noqa: E402
from animgan.model import data as mdata  # noqa: E402
from animgan.model import fk  # noqa: E402
from animgan.model.checkpoint import load_checkpoint  # noqa: E402
from animgan.model.config import TrainConfig  # noqa: E402
from animgan.model.generate import generate  # noqa: E402
from animgan.model.losses import hold_last, st_loss  # noqa: E402
from animgan.model.networks import Discriminator, Generator, spatial_adjacency  # noqa: E402
from animgan.model.steps import build_networks  # noqa: E402
from animgan.model.train import train  # noqa: E402
from animgan.ops import canonical_bvh, contacts  # noqa: E402
from animgan.ops.kinematics import forward_kinematics  # noqa: E402
from animgan.pipeline.rows import clips_to_table  # noqa: E402
from animgan.pipeline.samples import bvh as bvh_samples  # noqa: E402
from animgan.schemas.shards import validate_table  # noqa: E402


def _random_quats(rng, shape):
    q = rng.normal(size=shape + (4,))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_fk_matches_numpy():
    rng = np.random.default_rng(0)
    q = _random_quats(rng, (13, sk.N_JOINTS)) * rng.uniform(0.5, 2.0, (13, sk.N_JOINTS, 1))  # any norm
    root = rng.normal(size=(13, 3))
    want = forward_kinematics(q, root, with_end_sites=True)
    got = fk.forward_kinematics(torch.from_numpy(q), torch.from_numpy(root), with_end_sites=True).numpy()
    assert np.abs(got - want).max() < 1e-5
    rel = fk.forward_kinematics(torch.from_numpy(q)).numpy()  # hips-relative
    assert np.abs(rel - (want[:, :21] - root[:, None])).max() < 1e-5
    qt = torch.from_numpy(q).float().requires_grad_()
    fk.forward_kinematics(qt).sum().backward()
    assert torch.isfinite(qt.grad).all() and qt.grad.abs().sum() > 0


def test_adjacency_is_the_skeleton():
    A = spatial_adjacency()
    assert A.shape == (3, 21, 21)
    np.testing.assert_allclose(A.sum(axis=(0, 1)), 1.0, atol=1e-6)  # normalize_digraph columns
    for j, p in enumerate(sk.PARENTS):
        if p >= 0:
            assert (
                A[1, p, j] > 0 and A[2, j, p] > 0
            )  # parent -> child is centripetal input, child -> parent centrifugal
    assert (A[1:].sum(0) > 0).sum() == 2 * (sk.N_JOINTS - 1)


@pytest.mark.parametrize("model", ["stc", "cgan"])
@pytest.mark.parametrize("T", [1, 2, 7, 33])
def test_shapes_any_length(model, T):
    g = Generator(model, n_labels=4, hidden=16)
    d = Discriminator(model, n_labels=4, channels=8)
    codes, labels = torch.randn(3, T, 20), torch.tensor([0, 1, 3])
    rot = g(codes, labels, torch.randn(3, T, 30))
    assert rot.shape == (3, T, 21, 4)
    torch.testing.assert_close(rot.norm(dim=-1), torch.ones(3, T, 21))
    assert d(rot, codes, labels, torch.ones(3, T)).shape == (3,)


def test_losses_and_padding():
    x = torch.arange(2 * 5, dtype=torch.float32).view(2, 5, 1)
    mask = torch.tensor([[1, 1, 1, 0, 0], [1, 1, 1, 1, 1]], dtype=torch.float32)
    held = hold_last(x, mask)
    assert held[0, :, 0].tolist() == [0, 1, 2, 2, 2] and held[1, :, 0].tolist() == [5, 6, 7, 8, 9]
    p = torch.randn(2, 5, 21, 3)
    w = torch.ones(2, 21)
    total, cond, smooth = st_loss(p, p, w, mask, 1.0, 0.5)
    assert float(cond) == 0.0 and float(smooth) > 0
    static = p[:, :1].expand(-1, 5, -1, -1)
    assert float(st_loss(p, static, w, mask, 1.0, 0.5)[2]) == 0.0  # a still pose is perfectly smooth
    w2 = torch.zeros(2, 21)
    w2[:, 7] = 21.0  # only one joint matters
    q = p.clone()
    q[..., 3, :] += 1.0  # move another joint
    assert float(st_loss(p, q, w2, mask, 1.0, 0.0)[1]) == 0.0


@pytest.fixture(scope="module")
def dataset(sample_corpus, tmp_path_factory):
    from animgan.pipeline.build import build
    from animgan.pipeline.stages import StageSettings, run_stages

    out = tmp_path_factory.mktemp("model_ds")
    build([sample_corpus], out, progress=False, workers=1)
    # the ST-NBNN stage is slow and has its own tests; without it the trainer weighs joints equally
    run_stages(out, StageSettings(embedding_epochs=5), progress=False, only=["embedding", "augment", "negatives"])
    return out


def test_dataset_reads_shards(dataset):
    td = mdata.load_training_data(dataset, "stc")
    assert len(td.train) > 0 and len(td.negatives) > 0 and not td.main_joints
    assert set(td.train.splits) == {"train"}
    ds = mdata.WindowDataset(td.train, 8, seed=0)
    item = ds[0]
    assert item["rotations"].shape == (8, 21, 4) and item["codes"].shape == (8, 20)
    assert np.abs(item["codes"]).sum() > 0
    ds.set_epoch(1)
    lengths = np.diff(td.train.starts)
    long = int(np.argmax(lengths))
    starts = {ds.window(long)[0]}
    for e in range(2, 6):
        ds.set_epoch(e)
        starts.add(ds.window(long)[0])
    assert len(starts) > 1  # random windows per epoch
    short = int(np.argmin(lengths))
    it = mdata.WindowDataset(td.train, int(lengths[short]) + 3)[short]
    assert it["mask"].sum() == lengths[short] and (it["rotations"][-1] == it["rotations"][-4]).all()


def test_a_label_outside_the_vocabulary_is_an_error_not_class_0(corpus):
    table = clips_to_table(corpus)
    labels = sorted({c.provenance.label for c in corpus})
    assert len(mdata.clip_arrays(table, vocab=labels).labels) == len(corpus)
    with pytest.raises(ValueError, match="vocabulary"):
        mdata.clip_arrays(table, vocab=labels[1:])


def test_main_joint_weights_file(tmp_path):
    assert mdata.load_main_joint_weights(tmp_path) is None
    (tmp_path / "main_joints").mkdir()
    w = np.zeros((2, 21), np.float32)
    w[0, [6, 7]] = [3.0, 1.0]
    pq.write_table(
        pa.table({"seq_id": ["a", "b"], "weights": w.tolist()}), tmp_path / "main_joints" / "main_joints.parquet"
    )
    got = mdata.load_main_joint_weights(tmp_path)
    np.testing.assert_allclose(got["a"].mean(), 1.0, rtol=1e-6)
    assert got["a"][6] == pytest.approx(3 * got["a"][7]) and got["a"][0] == 0
    np.testing.assert_allclose(got["b"], 1.0)  # all zero -> equal weights


def _tensors(sd):
    return {k: v for k, v in sd.items() if isinstance(v, torch.Tensor)}


def test_training_moves_and_resumes_identically(dataset, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    train(dataset, a, "stc", epochs=2, seed=3, **TINY)
    with open(a / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and [int(r["step"]) for r in rows] == [1, 2, 3, 4]
    assert len({r["loss_g"] for r in rows}) > 1 and len({r["loss_d"] for r in rows}) > 1
    ck = torch.load(a / "last.pt", weights_only=True)  # plain tensors and metadata only
    assert ck["epoch"] == 2 and ck["step"] == 4
    g0, _ = build_networks(TrainConfig.from_dict(ck["config"]), len(ck["vocab"]))
    moved = [k for k, v in g0.state_dict().items() if not torch.equal(v, ck["G"][k])]
    assert moved
    with pytest.raises(FileExistsError):
        train(dataset, a, "stc", epochs=4, seed=3, **TINY)
    train(dataset, a, "stc", epochs=4, seed=3, resume=True, **TINY)
    train(dataset, b, "stc", epochs=4, seed=3, **TINY)
    ca, cb = load_checkpoint(a / "last.pt"), load_checkpoint(b / "last.pt")
    for key in ("G", "D"):
        for k, v in ca[key].items():
            assert torch.equal(v, cb[key][k]), (key, k)
    assert ca["opt_g"]["param_groups"][0]["lr"] == cb["opt_g"]["param_groups"][0]["lr"]
    with open(a / "metrics.csv", newline="") as f:
        ra = list(csv.DictReader(f))
    with open(b / "metrics.csv", newline="") as f:
        rb = list(csv.DictReader(f))
    assert [r["loss_g"] for r in ra] == [r["loss_g"] for r in rb] and len(ra) == 8
    assert (a / "loss_curves.png").stat().st_size > 0 and (a / "checkpoints" / "epoch_0003.pt").is_file()
    import json

    assert json.loads((a / "summary.json").read_text())["seconds"] >= ck["seconds"] > 0  # time adds up
    before = (a / "summary.json").read_text()
    assert train(dataset, a, "stc", epochs=4, seed=3, resume=True, **TINY) == json.loads(before)  # nothing to do
    assert (a / "summary.json").read_text() == before  # the record is kept


def test_a_run_resumes_after_its_generation_is_gone(dataset, tmp_path):
    """A checkpoint names the pose embedding of the generation it was started on; a later build
    publishes another and removes that one.  Resuming then goes on with the run's own copy (the
    embedding its G learnt to read) instead of failing on the vanished path."""
    from animgan.model.checkpoint import EMBEDDING_COPY, save_checkpoint

    run = tmp_path / "r"
    train(dataset, run, "stc", epochs=1, seed=0, **TINY)
    ck = load_checkpoint(run / "last.pt")
    ck["config"]["embedding"] = str(tmp_path / "gone" / ".generations" / "g000001" / "embedding.onnx")
    save_checkpoint(run / "last.pt", ck)
    train(dataset, run, "stc", epochs=2, seed=0, resume=True, **TINY)
    again = load_checkpoint(run / "last.pt")
    assert again["epoch"] == 2 and again["config"]["embedding"] == str(run / EMBEDDING_COPY)


@pytest.fixture(scope="module")
def stc_run(dataset, tmp_path_factory):
    run = tmp_path_factory.mktemp("stc_run")
    train(dataset, run, "stc", epochs=1, seed=0, **TINY)
    return run


def _check_bvh_files(files):
    for f in files:
        parsed = bvh_format.parse(open(f).read())
        assert [n for n, e in zip(parsed.names, parsed.is_end) if not e] == [
            n for n in canonical_bvh.canonical_hierarchy()[0] if n in sk.JOINTS
        ]
        assert set(sk.JOINTS) <= set(parsed.names)
        assert parsed.frame_time == pytest.approx(0.2)
        rot, root = canonical_bvh.bvh_to_canonical(parsed)
        assert rot.shape[1:] == (21, 4) and np.isfinite(rot).all()
    return parsed


def test_generate_from_seq_id_and_bvh(dataset, stc_run, tmp_path, sample_corpus):
    td = mdata.load_training_data(dataset, "stc")
    ref = td.train.seq_ids[0]
    s = generate(stc_run, ref, 2, tmp_path / "g1", seed=1)
    assert len(s["files"]) == 2 and s["valid"] and s["reference"] == ref
    parsed = _check_bvh_files(s["files"])
    assert parsed.n_frames == int(np.diff(td.train.starts)[0])
    from PIL import Image

    with Image.open(s["preview"]) as im:
        assert im.n_frames == parsed.n_frames
    # the BVH, read back, makes clips that pass the shard validator
    from dataclasses import replace

    from animgan.model.generate import reference_clip
    from animgan.ops.clips import normalise

    base = reference_clip(ref, dataset)
    clips = []
    for i, f in enumerate(s["files"]):
        r, p = canonical_bvh.bvh_to_canonical(bvh_format.parse(open(f).read()))
        r, p = normalise(r, p)
        clips.append(
            replace(
                base,
                seq_id=f"gen{i}",
                rotations=r.astype(np.float32),
                root_position=p.astype(np.float32),
                kind="augmented",
                derived_from=[ref],
                operator="stc-gan",
            )
        )
    assert validate_table(clips_to_table(clips)) == []
    # a BVH file as the reference
    src = sorted((sample_corpus / "bvh").rglob("*.bvh"))[0]
    s2 = generate(stc_run, src, 1, tmp_path / "g2", preview=False)
    _check_bvh_files(s2["files"])
    assert s2["preview"] is None
    # different seeds give different clips
    s3 = generate(stc_run, ref, 1, tmp_path / "g3", seed=2, preview=False)
    assert open(s3["files"][0]).read() != open(s["files"][0]).read()
    # the feet are planted by default; --no-foot-cleanup writes the generator's own, and the
    # cleanup only ever turns the legs' hip, knee and ankle
    assert len(s3["foot_cleanup"]) == 1 and set(s3["foot_cleanup"][0]) == {
        "contact_left",
        "contact_right",
        "frames_edited",
    }
    raw = generate(stc_run, ref, 1, tmp_path / "g4", seed=2, preview=False, foot_cleanup=False)
    assert raw["foot_cleanup"] is None
    r_clean, _ = canonical_bvh.bvh_to_canonical(bvh_format.parse(open(s3["files"][0]).read()))
    r_raw, _ = canonical_bvh.bvh_to_canonical(bvh_format.parse(open(raw["files"][0]).read()))
    legs = [j for leg in contacts.LEGS for j in leg[:3]]
    rest = [j for j in range(sk.N_JOINTS) if j not in legs]
    assert np.abs(np.abs(np.sum(r_clean[:, rest] * r_raw[:, rest], -1)) - 1).max() < 1e-6


def test_cgan_with_label(dataset, tmp_path, capsys):
    run = tmp_path / "cgan"
    train(dataset, run, "cgan", epochs=1, seed=0, **TINY)
    ck = load_checkpoint(run / "last.pt")
    assert ck["config"]["model"] == "cgan" and any("embedding" in k for k in ck["G"])
    assert mdata.NO_LABEL not in ck["vocab"]  # an unlabelled clip is no class (issue 31)
    label = ck["vocab"][0]
    td = mdata.load_training_data(dataset, "cgan")
    rc = main(
        [
            "generate",
            str(run),
            "--reference",
            td.train.seq_ids[0],
            "-n",
            "2",
            "-o",
            str(tmp_path / "out"),
            "--label",
            label,
            "--no-preview",
        ]
    )
    assert rc == 0
    files = sorted((tmp_path / "out").glob("*.bvh"))
    assert len(files) == 2
    _check_bvh_files(files)
    assert main(["generate", str(run), "-n", "1", "-o", str(tmp_path / "o2"), "--label", "no-such-label"]) == 2
    assert "not one the C-GAN was trained on" in capsys.readouterr().err
    s = generate(run, None, 1, tmp_path / "o3", label=label, frames=6, preview=False)  # no reference at all
    assert bvh_format.parse(open(s["files"][0]).read()).n_frames == 6


def test_cgan_on_the_style_column(dataset, tmp_path):
    """--label-field style: the C-GAN's vocabulary is the styles, a reference's style is the
    default condition, and the generated clips carry it in their style column."""
    from animgan.schemas import manifest as mf

    styles = {s for s in mf.read_table(dataset, columns=["style", "split"]).column("style").to_pylist() if s}
    assert len(styles) >= 2
    run = tmp_path / "cgan_style"
    train(dataset, run, "cgan", epochs=1, seed=0, label_field="style", **TINY)
    ck = load_checkpoint(run / "last.pt")
    assert ck["config"]["label_field"] == "style" and set(ck["vocab"]) == styles
    td = mdata.load_training_data(dataset, "cgan", label_field="style")
    ref = td.train.seq_ids[0]
    s = generate(run, ref, 2, tmp_path / "out", preview=False)
    assert s["label_field"] == "style" and s["label"] in styles
    with pytest.raises(ValueError, match="label field"):
        mdata.load_training_data(dataset, "cgan", label_field="subject")


def test_ddp_two_cpu_processes(dataset, tmp_path):
    """`torchrun --nproc_per_node 2 -m animgan train ...` on the CPU (gloo): each rank reads its
    own part of the shards; rank 0 writes metrics and the checkpoint."""
    import socket
    import subprocess
    import sys

    run = tmp_path / "ddp"
    with socket.socket() as sock:  # a free port, so parallel runs on one machine do not collide
        sock.bind(("127.0.0.1", 0))
        port = str(sock.getsockname()[1])
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node",
        "2",
        "--master_port",
        port,
        "-m",
        "animgan",
        "train",
        str(dataset),
        "-o",
        str(run),
        "--model",
        "cgan",
        "--epochs",
        "1",
        "--max-steps-per-epoch",
        "2",
        "--batch-size",
        "4",
        "--frames",
        "8",
        "--threads",
        "1",
        "--no-progress",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert (run / "checkpoints" / "last.pt").is_file() or (run / "last.pt").is_file() or any(run.rglob("last.pt"))
    rows = (run / "metrics.csv").read_text().strip().splitlines()
    assert len(rows) >= 2
    import torch

    ck = torch.load(next(run.rglob("last.pt")), weights_only=True)
    assert isinstance(ck, dict)


def test_generate_onto_a_user_rig(dataset, stc_run, tmp_path):
    """`animgan generate ... --rig TEMPLATE.bvh`: the files use the template's hierarchy."""
    td = mdata.load_training_data(dataset, "stc")
    rot, root = np.tile([1.0, 0, 0, 0], (2, 21, 1)), np.zeros((2, 3))
    template = tmp_path / "mixamo_like.bvh"
    bvh_format.write(template, bvh_samples.rig_bvh(rot, root, 30.0, "mixamo"))
    s = generate(stc_run, td.train.seq_ids[0], 1, tmp_path / "g", seed=0, preview=False, rig=template)
    out = bvh_format.parse(open(s["files"][0]).read())
    assert [n for n, e in zip(out.names, out.is_end) if not e] == [
        n for n, e in zip(bvh.read(template).names, bvh.read(template).is_end) if not e
    ]
    assert out.names[0].startswith("mixamorig:") and out.frame_time == pytest.approx(0.2)


def test_choose_lambdas_on_val(dataset, tmp_path):
    """The sweep trains one short run per pair, scores each on the val split and keeps the best."""
    import json

    from animgan.model.sweep import choose_lambdas

    res = choose_lambdas(dataset, tmp_path / "sweep", grid1=(0.25, 1.0), grid2=(0.0,), epochs=1, seed=0, **TINY)
    assert [(s["lambda1"], s["lambda2"]) for s in res["scores"]] == [(0.25, 0.0), (1.0, 0.0)]
    assert all(np.isfinite(s["score"]) and s["val_st_cond"] > 0 for s in res["scores"])
    best = min(res["scores"], key=lambda s: s["score"])
    assert res["best"] == {"lambda1": best["lambda1"], "lambda2": best["lambda2"]}
    assert json.loads((tmp_path / "sweep" / "lambdas.json").read_text())["best"] == res["best"]
    ck = load_checkpoint(tmp_path / "sweep" / "l1_1_l2_0" / "last.pt")
    assert ck["config"]["lambda1"] == 1.0 and ck["config"]["phi_scale"] > 0


def test_configs_saved_before_a_setting_keep_their_behaviour():
    old = TrainConfig.from_dict({"model": "stc", "lambda1": 1.0})  # a config older than g_skip etc.
    assert old.g_skip is False and old.phi_scale == 1.0 and old.label_field == "label"
    assert (old.d_optim, old.d_cond, old.ms_weight) == ("sgd", "concat", 0.0)
    new = TrainConfig.from_dict(vars(TrainConfig()))
    assert new.g_skip is True and new.phi_scale == 0.0


def test_noise_per_clip_or_per_frame():
    from animgan.model.networks import sample_noise

    z = sample_noise(3, 7, torch.Generator().manual_seed(0), "clip")
    assert z.shape == (3, 7, 30) and torch.equal(z[:, :1].expand(-1, 7, -1), z) and not torch.equal(z[0], z[1])
    zf = sample_noise(3, 7, torch.Generator().manual_seed(0), "frame")
    assert zf.shape == (3, 7, 30) and not torch.equal(zf[:, 0], zf[:, 1])
    with pytest.raises(ValueError, match="noise mode"):
        sample_noise(1, 2, torch.Generator(), "sometimes")


@pytest.mark.blender
def test_generated_bvh_imports_in_blender(stc_run, dataset, tmp_path):
    """Generated files (canonical rig) import in Blender with the joints where our FK puts them."""
    import shutil

    if shutil.which("blender") is None:
        pytest.skip("blender is not installed")
    from test_blender import assert_blender_matches

    ref = mdata.load_training_data(dataset, "stc").val.seq_ids[0]
    s = generate(stc_run, ref, 1, tmp_path / "gen", preview=False)
    path = s["files"][0]
    rot, root = canonical_bvh.bvh_to_canonical(bvh_format.parse(open(path).read()))
    assert_blender_matches(tmp_path / "gen" / path.split("/")[-1], rot, root)


def test_smooth_noise_is_a_slow_unit_variance_path():
    from animgan.model.networks import SMOOTH_RHO, sample_noise

    z = sample_noise(400, 40, torch.Generator().manual_seed(0), "smooth").double()
    assert z.shape == (400, 40, 30)
    assert abs(float(z.var()) - 1.0) < 0.05  # unit variance at every frame
    lag1 = float((z[:, 1:] * z[:, :-1]).mean())
    assert abs(lag1 - SMOOTH_RHO) < 0.03  # neighbours correlate
    assert abs(float((z[:, 20:] * z[:, :-20]).mean()) - SMOOTH_RHO**20) < 0.03  # far frames much less


def test_train_step_outside_train_needs_a_settled_config(dataset):
    """Callers of train_step other than train() (the benchmark) settle the config the same way;
    an unsettled one (no noise mode, no per-model settings) is refused rather than trained
    with a wrong scale."""
    from torch.utils.data import DataLoader

    from animgan.model.config import settle_config
    from animgan.model.steps import build_optimisers, train_step

    td = mdata.load_training_data(dataset, "cgan")
    cfg = TrainConfig(model="cgan", batch_size=4, frames=8, g_hidden=16, d_channels=8)
    batch = next(iter(DataLoader(mdata.WindowDataset(td.train, cfg.frames), batch_size=4)))
    with pytest.raises(ValueError, match="settle_config"):
        build_networks(cfg, len(td.vocab))
    settle_config(cfg, td.pose_spread, td.label_spread)
    assert cfg.phi_scale == td.pose_spread > 0 and cfg.noise == "smooth"
    assert cfg.ms_target == td.label_spread > 0
    assert (cfg.d_optim, cfg.d_cond, cfg.dropout) == ("adam", "projection", 0.0)  # the C-GAN's own
    g, d = build_networks(cfg, len(td.vocab))
    opt_g, opt_d, _, _ = build_optimisers(cfg, g, d)
    assert isinstance(opt_d, torch.optim.Adam) and d.cond_mode == "projection"
    m = train_step(batch, None, g, d, opt_g, opt_d, cfg, torch.Generator().manual_seed(0))
    assert all(np.isfinite(v) for k, v in m.items() if k != "d_neg")


def test_projection_discriminator_reads_the_label():
    """The C-GAN's D scores the same motion differently under different labels (projection
    term)."""
    torch.manual_seed(0)
    d = Discriminator("cgan", n_labels=3, channels=8, cond_mode="projection").eval()
    rot = torch.nn.functional.normalize(torch.randn(2, 6, 21, 4), dim=-1)
    codes = torch.zeros(2, 6, 20)
    a = d(rot, codes, torch.tensor([0, 0]))
    b = d(rot, codes, torch.tensor([1, 2]))
    assert a.shape == (2,) and not torch.allclose(a, b)
    with pytest.raises(ValueError, match="cond_mode"):
        Discriminator("cgan", n_labels=3, cond_mode="sum")


def test_mode_seeking_term_trains(dataset):
    from torch.utils.data import DataLoader

    from animgan.model.config import settle_config
    from animgan.model.steps import build_optimisers, train_step

    td = mdata.load_training_data(dataset, "cgan")
    cfg = settle_config(
        TrainConfig(model="cgan", batch_size=4, frames=8, g_hidden=16, d_channels=8), td.pose_spread, td.label_spread
    )
    assert cfg.ms_weight > 0 and cfg.ms_target == td.label_spread
    batch = next(iter(DataLoader(mdata.WindowDataset(td.train, cfg.frames), batch_size=4)))
    g, d = build_networks(cfg, len(td.vocab))
    opt_g, opt_d, _, _ = build_optimisers(cfg, g, d)
    m = train_step(batch, None, g, d, opt_g, opt_d, cfg, torch.Generator().manual_seed(0))
    assert 0 < m["loss_g_ms"] <= 1  # hinge: an untrained G's two samples are closer than real ones
    assert m["loss_g"] == pytest.approx(m["loss_g_adv"] + m["loss_st"] + cfg.ms_weight * m["loss_g_ms"], rel=1e-5)


def test_auxiliary_classifier_term(dataset):
    """AC-GAN option: D's label head reads the motion alone, both losses enter their totals, the
    head learns, and an unlabelled clip is left out of the term instead of taught as a class."""
    from torch.utils.data import DataLoader

    from animgan.model.config import settle_config
    from animgan.model.steps import build_optimisers, class_loss, train_step

    td = mdata.load_training_data(dataset, "stc")
    cfg = settle_config(
        TrainConfig(model="stc", batch_size=4, frames=8, g_hidden=16, d_channels=8, aux_weight=1.0), td.pose_spread
    )
    batch = next(iter(DataLoader(mdata.WindowDataset(td.train, cfg.frames), batch_size=4)))
    g, d = build_networks(cfg, len(td.vocab))
    assert d.classify is not None and d.classify.out_features == len(td.vocab)
    off = settle_config(TrainConfig(model="stc", aux_weight=0.0), td.pose_spread)
    assert build_networks(off, 3)[1].classify is None
    with pytest.raises(ValueError, match="label head"):
        build_networks(off, 3)[1](batch["rotations"], batch["codes"], batch["label"], batch["mask"], classes=True)
    before = d.classify.weight.detach().clone()
    opt_g, opt_d, _, _ = build_optimisers(cfg, g, d)
    m = train_step(batch, None, g, d, opt_g, opt_d, cfg, torch.Generator().manual_seed(0))
    assert m["loss_d_cls"] > 0 and m["loss_g_cls"] > 0
    assert m["loss_d"] == pytest.approx(
        m["loss_d_real"] + m["loss_d_fake"] + cfg.aux_weight * m["loss_d_cls"], rel=1e-5
    )
    assert not torch.equal(before, d.classify.weight)
    labels = torch.tensor([0, mdata.IGNORE_INDEX, 1, mdata.IGNORE_INDEX])
    logits = torch.randn(4, 3, requires_grad=True)
    assert float(class_loss(logits, labels).detach()) == pytest.approx(
        float(torch.nn.functional.cross_entropy(logits[[0, 2]], labels[[0, 2]]))
    )
    none = class_loss(logits, torch.full((4,), mdata.IGNORE_INDEX))
    assert float(none) == 0.0 and none.requires_grad  # no NaN when a batch has no label


def _clips(poses_per_clip: list[np.ndarray], labels: list[int]) -> mdata.ClipArrays:
    rot = np.concatenate(poses_per_clip).astype(np.float32)
    starts = np.concatenate([[0], np.cumsum([len(p) for p in poses_per_clip])]).astype(np.int64)
    n = len(poses_per_clip)
    return mdata.ClipArrays(
        [f"c{i}" for i in range(n)],
        rot,
        np.zeros((len(rot), 3), np.float32),
        np.zeros((len(rot), 20), np.float32),
        starts,
        np.array(labels, dtype=np.int64),
        np.ones((n, 21), np.float32),
        ["train"] * n,
    )


def test_label_spread_measures_same_label_pairs():
    from scipy.spatial.transform import Rotation

    ident = np.tile([1.0, 0, 0, 0], (4, 21, 1))
    bent = ident.copy()
    bent[:, sk.INDEX["LeftArm"]] = Rotation.from_euler("z", 80, degrees=True).as_quat(scalar_first=True)
    # each label's clips hold one pose: two same-label clips never differ
    assert mdata.label_spread(_clips([ident, ident, bent, bent], [0, 0, 1, 1])) == 0.0
    mixed = mdata.label_spread(_clips([ident, bent, ident, bent], [0, 0, 1, 1]))
    assert mixed > 0.01
    assert mdata.label_spread(_clips([ident, bent], [0, 1])) == 0.0  # no label has two clips
    assert mdata.label_spread(_clips([ident, bent, ident, bent], [0, 0, 1, 1]), seed=0) == mixed


def test_cgan_resumes_identically(dataset, tmp_path):
    """The C-GAN's step draws a second noise (diversity term) and its D uses Adam: a resumed
    run still continues bit-identically."""
    a, b = tmp_path / "a", tmp_path / "b"
    train(dataset, a, "cgan", epochs=1, seed=5, **TINY)
    train(dataset, a, "cgan", epochs=2, seed=5, resume=True, **TINY)
    train(dataset, b, "cgan", epochs=2, seed=5, **TINY)
    ca, cb = load_checkpoint(a / "last.pt"), load_checkpoint(b / "last.pt")
    assert ca["config"]["d_optim"] == "adam" and ca["config"]["ms_weight"] > 0 and ca["config"]["ms_target"] > 0
    for key in ("G", "D"):
        for k, v in ca[key].items():
            assert torch.equal(v, cb[key][k]), (key, k)
    with open(a / "metrics.csv", newline="") as f:
        ra = list(csv.DictReader(f))
    with open(b / "metrics.csv", newline="") as f:
        rb = list(csv.DictReader(f))
    assert [r["loss_g_ms"] for r in ra] == [r["loss_g_ms"] for r in rb] and len(ra) == 4


def test_train_options_come_from_the_config():
    """`animgan train`'s options are TrainConfig's fields: same names, types and defaults."""
    from animgan.cli import parser
    from animgan.commands.train import CLI_OPTIONS

    p = parser("train")
    d = TrainConfig()
    a = p.parse_args(["train", "data", "-o", "run"])
    assert {n: getattr(a, n) for n in CLI_OPTIONS} == {n: getattr(d, n) for n in CLI_OPTIONS}
    a = p.parse_args(["train", "data", "-o", "run", "--d-lr", "0.5", "--noise", "clip", "--max-steps-per-epoch", "3"])
    assert (a.d_lr, a.noise, a.max_steps_per_epoch) == (0.5, "clip", 3)
    with pytest.raises(SystemExit):
        p.parse_args(["train", "data", "-o", "run", "--noise", "loud"])


def test_an_unlabelled_clip_is_no_class(dataset):
    """Issue 31: the trainer's vocabulary never holds NO_LABEL; a clip without a label gets
    IGNORE_INDEX, the C-GAN's training set leaves it out, and a vocabulary with NO_LABEL (an old
    checkpoint's) is refused rather than matched."""
    import pyarrow as pa

    table = mdata.read_all(dataset)
    labels = table.column("label").to_pylist()
    cut = [None if i % 3 == 0 else x for i, x in enumerate(labels)]
    t = table.set_column(table.schema.get_field_index("label"), "label", pa.array(cut, pa.string()))
    vocab = mdata.label_vocabulary(t)
    assert mdata.NO_LABEL not in vocab and vocab == sorted(set(cut) - {None})
    arrays = mdata.clip_arrays(t, vocab=vocab)
    got = arrays.labels.tolist()
    assert [x == mdata.IGNORE_INDEX for x in got] == [x is None for x in cut]
    assert [vocab[i] for i in got if i >= 0] == [x for x in cut if x is not None]
    kept = mdata.labelled(dataset, t, "label")
    assert kept.num_rows == sum(x is not None for x in cut) < t.num_rows
    with pytest.raises(ValueError, match="is not a label"):
        mdata.clip_arrays(t, vocab=[mdata.NO_LABEL, *vocab])
    with pytest.raises(ValueError, match="no clip has"):
        mdata.labelled(
            dataset,
            t.set_column(t.schema.get_field_index("label"), "label", pa.nulls(t.num_rows, pa.string())),
            "label",
        )
