"""Per-image predictions (effgrasp.predictions): source-pixel grasps against an oracle, the rows' decision equal to
the metric's on every row, and predictions.csv / gallery.png written by effgrasp-eval and effgrasp-train's test
stage, the same from one process and from two (DDP)."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely
import torch
from compose import compose_config

from effgrasp.data.warp import crop_resize_matrix
from effgrasp.geometry import angle_difference, grasps_to_polygons, polygons_to_grasps
from effgrasp.metrics import GraspSuccessRate, grasp_success
from effgrasp.predictions import (
    PREDICTION_COLUMNS,
    batch_columns,
    decision_from_columns,
    join_columns,
    read_predictions,
    source_grasps,
    write_predictions,
)

REPO = Path(__file__).resolve().parents[1]
TINY = ["model=effgrasp_lite", "data.output_size=96", "data.batch_size=4", "trainer.max_epochs=1",
        "++trainer.limit_train_batches=2", "++trainer.limit_val_batches=1", "~callbacks.progress_bar",
        "trainer.enable_model_summary=false", "trainer.enable_progress_bar=false", "logger=csv"]
# A lenient metric so that a barely trained net has right and wrong rows (its rectangles are slivers).
LENIENT = ["module.threshold=-10", "module.iou_threshold=0.002", "module.angle_threshold_deg=60"]


def similarity(angle: float, scale: float, flip: bool, shift: tuple[float, float]) -> np.ndarray:
    """A (3, 3) similarity: optional mirror x -> -x, rotation by ``angle``, uniform ``scale``, then ``shift``."""
    mirror = np.diag([-1.0, 1.0, 1.0]) if flip else np.eye(3)
    c, s = math.cos(angle), math.sin(angle)
    rotate = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return np.array([[scale, 0, shift[0]], [0, scale, shift[1]], [0, 0, 1.0]]) @ rotate @ mirror


def test_source_grasps_invert_the_matrix_of_a_similarity_with_flips_and_rotations():
    """Oracle: a source rectangle's corners mapped to output pixels by the matrix (numpy), read back as a grasp
    there; `source_grasps` must return the source grasp (angle modulo pi) and the same corners."""
    rng = np.random.default_rng(0)
    matrices, sources = [], []
    for i in range(40):
        matrices.append(similarity(rng.uniform(-math.pi, math.pi), rng.uniform(0.1, 3.0), bool(i % 2),
                                   tuple(rng.uniform(-200, 200, 2))))
        sources.append([rng.uniform(0, 640), rng.uniform(0, 480), rng.uniform(-1.5, 1.5), rng.uniform(5, 90),
                        rng.uniform(3, 40)])
    matrices.append(crop_resize_matrix((480, 640), 224, 300, None))  # the eval crop of a Cornell image
    sources.append([320.0, 240.0, 0.3, 40.0, 20.0])
    source = torch.tensor(sources, dtype=torch.float64)
    corners = grasps_to_polygons(source).numpy()  # (B, 4, 2) source pixels
    matrix = np.stack(matrices)
    moved = np.einsum("bij,bkj->bki", matrix[:, :2, :2], corners) + matrix[:, None, :2, 2]
    output = polygons_to_grasps(torch.from_numpy(moved))  # (B, 5) in output pixels
    scores = torch.linspace(0.1, 0.9, len(sources), dtype=torch.float64)[:, None]
    back = source_grasps(torch.cat([output, scores], 1)[:, None], torch.from_numpy(matrix))[:, 0]
    torch.testing.assert_close(back[:, [0, 1, 3, 4]], source[:, [0, 1, 3, 4]], rtol=1e-9, atol=1e-7)
    assert angle_difference(back[:, 2], source[:, 2]).max() < 1e-9
    assert (back[:, 2] >= -math.pi / 2).all() and (back[:, 2] < math.pi / 2).all()
    torch.testing.assert_close(back[:, 5:], scores)
    # the same rectangle: its corners are the source corners (up to the corner order of a flip)
    again = grasps_to_polygons(back[:, :5]).numpy()
    for got, want in zip(again, corners, strict=True):
        assert shapely.Polygon(got).symmetric_difference(shapely.Polygon(want)).area < 1e-6


def random_batch(seed: int, size: int = 12, k: int = 3) -> tuple[dict, torch.Tensor]:
    """A collated-like batch around random ground truth (output pixels 0..96, some images without any, some with
    near misses), the identity as matrix, and (B, k, 6) predictions: jittered copies of ground truth and
    random grasps, some padding rows (all zero)."""
    rng = np.random.default_rng(seed)
    polygons, preds = [], []
    for i in range(size):
        n = 0 if i % 5 == 4 else int(rng.integers(1, 6))
        truth = torch.tensor(np.column_stack([rng.uniform(10, 86, (n, 2)), rng.uniform(-1.5, 1.5, n),
                                              rng.uniform(10, 40, n), rng.uniform(5, 15, n)]), dtype=torch.float64)
        polygons.append(grasps_to_polygons(truth).float())
        rows = []
        for r in range(k):
            if n and rng.random() < 0.6:
                base = truth[int(rng.integers(n))].numpy()
                jitter = np.array([rng.normal(0, 4), rng.normal(0, 4), rng.normal(0, 0.5), rng.normal(0, 6), 0.0])
                grasp = base + jitter
                grasp[4] = abs(grasp[3]) / 2
            else:
                grasp = np.array([*rng.uniform(0, 96, 2), rng.uniform(-1.5, 1.5), *rng.uniform(5, 40, 2)])
            rows.append([*grasp, 0.0 if (i % 7 == 6 and r == k - 1) else rng.uniform(0.05, 1.0)])
        rows.sort(key=lambda row: -row[5])
        preds.append(rows)
    batch = {"index": torch.arange(size) * 10 + seed, "path": [f"/data/img{seed}_{i}.png" for i in range(size)],
             "object_id": [f"obj{i % 4}" for i in range(size)], "matrix": torch.eye(3, dtype=torch.float64).repeat(size, 1, 1),
             "polygons": polygons}
    return batch, torch.tensor(preds, dtype=torch.float32)


def shapely_iou(a: np.ndarray, b: np.ndarray) -> float:
    pa, pb = shapely.Polygon(a), shapely.Polygon(b)
    return pa.intersection(pb).area / pa.union(pb).area


def test_rows_state_the_metrics_own_decision_and_the_reference_ground_truth():
    """On every row: top1/topk_correct are `grasp_success` of that image (the metric's public function), the row's
    columns imply the same decision, their sums are GraspSuccessRate's; best_iou and angle_diff_deg are those of
    the reference rectangle, checked with shapely (a match of largest IoU, else the largest IoU of all; ties, such
    as no overlap at all, by the nearest centre)."""
    total = GraspSuccessRate()
    right = 0
    for seed in range(4):
        batch, grasps = random_batch(seed)
        columns = batch_columns(batch, grasps)
        total.update(grasps, batch["polygons"])
        assert columns["path"] == batch["path"] and columns["index"].tolist() == batch["index"].tolist()
        for i in range(len(batch["path"])):
            truth = batch["polygons"][i].double().numpy()
            ok = grasp_success(grasps[i], batch["polygons"][i])
            assert columns["top1_correct"][i] == int(ok[0]) and columns["topk_correct"][i] == int(ok.any())
            row = {name: columns[name][i] for name in ("score", "best_iou", "angle_diff_deg")}
            assert decision_from_columns(row) == bool(ok[0])
            assert columns["n_gt"][i] == len(truth)
            if not len(truth):
                assert columns["best_iou"][i] == 0 and math.isnan(columns["angle_diff_deg"][i])
                continue
            top = grasps[i, 0].double()
            mine = grasps_to_polygons(top[None, :5])[0].numpy()
            ious = np.array([shapely_iou(mine, t) for t in truth])
            angles = np.degrees(angle_difference(top[2], polygons_to_grasps(torch.from_numpy(truth))[:, 2]).numpy())
            matches = (ious > 0.25) & (angles < 30) & (float(top[5]) > 0)
            candidates = np.flatnonzero(matches) if matches.any() else np.arange(len(truth))
            tied = candidates[ious[candidates] >= ious[candidates].max() - 1e-12]  # e.g. no overlap: IoU 0
            best = tied[np.argmin(np.linalg.norm(truth[tied].mean(axis=1) - mine.mean(axis=0), axis=1))]
            assert columns["best_iou"][i] == pytest.approx(ious[best], abs=1e-9)
            assert columns["angle_diff_deg"][i] == pytest.approx(angles[best], abs=1e-9)
            right += int(ok[0])
    rates = total.compute()
    assert 0 < right < rates["n"]  # both kinds of rows were checked
    assert right == round(float(rates["top1"]) * int(rates["n"]))


def test_csv_round_trip_keeps_the_decision_and_orders_rows_by_index(tmp_path):
    chunks = [batch_columns(*random_batch(seed)) for seed in (2, 0, 1)]
    joined = join_columns(chunks)
    assert joined["index"].tolist() == sorted(joined["index"].tolist())
    paths = write_predictions(tmp_path, joined)
    assert [p.name for p in paths] == ["predictions.csv", "predictions_topk.csv"]
    rows = read_predictions(tmp_path)
    assert len(rows) == len(joined["index"]) and list(rows[0]) == list(PREDICTION_COLUMNS)
    for i, row in enumerate(rows):
        assert row["path"] == joined["path"][i] and row["top1_correct"] == joined["top1_correct"][i]
        assert decision_from_columns(row) == bool(row["top1_correct"])
    topk = paths[1].read_text().splitlines()
    assert topk[0] == "index,path,rank,cx,cy,angle,length,jaw,score,correct" and len(topk) == 1 + 3 * len(rows)
    first = topk[1].split(",")
    assert first[:3] == [str(rows[0]["index"]), rows[0]["path"], "1"] and float(first[3]) == rows[0]["cx"]


# ------------------------------------------------------------------------------------------ entry points
@pytest.fixture(scope="module")
def tiny_checkpoint(synthetic_root, tmp_path_factory) -> tuple[Path, Path]:
    """A tiny training run with the lenient metric (test part: the unseen-object scenes): (run dir, checkpoint)."""
    from effgrasp.train import train

    run_dir = tmp_path_factory.mktemp("tiny_run")
    cfg = compose_config("train", ["data=synthetic", f"data.root={synthetic_root / 'train'}",
                                   f"data.test_root={synthetic_root / 'test'}", *TINY, *LENIENT], run_dir)
    metrics = train(cfg)
    return run_dir, Path(metrics["checkpoint"] or run_dir / "checkpoints" / "last.ckpt")


def test_train_test_stage_writes_predictions_that_agree_with_its_metric(tiny_checkpoint):
    import json

    run_dir, _ = tiny_checkpoint
    metrics = json.loads((run_dir / "metrics.json").read_text())
    rows = read_predictions(run_dir / "predictions.csv")
    assert len(rows) == metrics["n"]["test"] == 6
    assert sum(r["top1_correct"] for r in rows) == round(metrics["test"]["acc"] * len(rows))
    assert sum(r["topk_correct"] for r in rows) == round(metrics["test"]["acc_topk"] * len(rows))
    assert all(Path(r["path"]).is_file() and "test" in Path(r["path"]).parts for r in rows)
    assert all(decision_from_columns(r, 60.0, 0.002) == bool(r["top1_correct"]) for r in rows)


def test_eval_rows_are_the_decoded_grasps_in_source_pixels(tiny_checkpoint, synthetic_root, tmp_path):
    """Each row's source-pixel top-1, mapped forward by its item's matrix, is the grasp the module decodes for
    that item (`GraspModule.predict_step`, output pixels); counts equal metrics.json's; gallery.png is written."""
    import lightning as L

    from effgrasp.config import load_checkpoint
    from effgrasp.eval import evaluate
    from effgrasp.module import GraspModule

    _, checkpoint = tiny_checkpoint
    cfg = compose_config("eval", [f"ckpt_path={checkpoint}", "data=synthetic", f"data.root={synthetic_root / 'train'}",
                                  "split=all", "gallery=4", "data.batch_size=5",
                                  "trainer.enable_progress_bar=false"], tmp_path)
    metrics = evaluate(cfg)
    rows = read_predictions(tmp_path)
    assert len(rows) == metrics["n"]["all"] == 12
    assert sum(r["top1_correct"] for r in rows) == round(metrics["all"]["acc"] * 12)
    assert (tmp_path / "gallery.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    net, info = load_checkpoint(checkpoint)
    module = GraspModule(net=net, **info["module"])
    from hydra.utils import instantiate

    from effgrasp.eval import data_config_for
    datamodule = instantiate(data_config_for(cfg.data, info["data"], "all"),
                             representation=instantiate(info["representation"]))
    datamodule.setup("test")
    loader = datamodule.loader("all")
    decoded = L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False).predict(module, loader)
    by_index = {int(i): g for batch in decoded for i, g in zip(batch["index"], batch["grasps"], strict=True)}
    for row in rows:
        matrix = loader.dataset[row["index"]]["matrix"].numpy()
        assert loader.dataset[row["index"]]["path"] == row["path"]
        source = torch.tensor([[row[k] for k in ("cx", "cy", "angle", "length", "jaw")]], dtype=torch.float64)
        corners = grasps_to_polygons(source)[0].numpy()
        moved = corners @ matrix[:2, :2].T + matrix[:2, 2]
        want = grasps_to_polygons(by_index[row["index"]][:1, :5].double())[0].numpy()
        assert shapely.Polygon(moved).symmetric_difference(shapely.Polygon(want)).area < 0.05 * max(
            shapely.Polygon(want).area, 1.0)
        assert row["score"] == pytest.approx(float(by_index[row["index"]][0, 5]), rel=1e-4, abs=1e-6)


def test_eval_under_ddp_with_two_processes_writes_the_one_process_file(tiny_checkpoint, synthetic_root, tmp_path):
    """``trainer=ddp`` with 2 CPU processes (gloo): the rows of both ranks, in index order, and the gallery of the
    failures of both: the files of one process."""
    from effgrasp.eval import evaluate

    _, checkpoint = tiny_checkpoint
    common = ["data=synthetic", f"data.root={synthetic_root / 'train'}", f"ckpt_path={checkpoint}", "split=all",
              "data.batch_size=2", "gallery=3", "trainer.enable_progress_bar=false"]
    evaluate(compose_config("eval", common, tmp_path / "one"))
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1"}
    result = subprocess.run([sys.executable, "-m", "effgrasp.eval", *common, "trainer=ddp", "trainer.accelerator=cpu",
                             "trainer.devices=2", "trainer.sync_batchnorm=false", f"hydra.run.dir={tmp_path / 'ddp'}"],
                            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    one = (tmp_path / "one" / "predictions.csv").read_text()
    assert (tmp_path / "ddp" / "predictions.csv").read_text() == one and len(one.splitlines()) == 1 + 12
    for name in ("predictions_topk.csv", "gallery.png"):  # the gallery: the worst of both ranks' failures
        assert (tmp_path / "ddp" / name).read_bytes() == (tmp_path / "one" / name).read_bytes(), name


def test_shipped_weights_on_cornell_rows_and_gallery(data_root, tmp_path):
    """The shipped depth net zero-shot on the real Cornell images: one row per image, source pixels inside the
    640 x 480 frame, the gallery of its confident failures."""
    from effgrasp.eval import evaluate

    checkpoint = REPO / "weights" / "effgrasp_lite-d.ckpt"  # its modality and depth_norm come from the file
    cfg = compose_config("eval", [f"ckpt_path={checkpoint}", "data=cornell", f"data.root={data_root / 'cornell'}",
                                  "split=all", "gallery=6", "trainer.precision=32-true",
                                  "trainer.enable_progress_bar=false"], tmp_path)
    metrics = evaluate(cfg)
    rows = read_predictions(tmp_path / "predictions.csv")
    assert len(rows) == metrics["n"]["all"] == 50
    assert sum(r["top1_correct"] for r in rows) == round(metrics["all"]["acc"] * 50)
    assert {Path(r["path"]).name[:7] for r in rows} == {f"pcd{i:04d}" for i in range(100, 150)}
    assert all(0 <= r["cx"] < 640 and 0 <= r["cy"] < 480 for r in rows)
    assert all(decision_from_columns(r) == bool(r["top1_correct"]) for r in rows)
    assert (tmp_path / "gallery.png").stat().st_size > 10_000


@pytest.mark.parametrize("value", [-1, "many", 2.5, True])
def test_gallery_setting_must_be_a_count(value):
    from effgrasp.errors import ConfigError
    from effgrasp.eval import gallery_size

    with pytest.raises(ConfigError, match=r"^gallery=.*: expected a whole number of images >= 0"):
        gallery_size(value)
    assert gallery_size(0) == 0 and gallery_size(12) == 12


def test_eval_with_trials_writes_each_images_outcome_and_compare_pairs_them(tiny_checkpoint, synthetic_root, tmp_path):
    """``sgt=true``: one trial per image, its outcome, cause, executed rank and command in predictions.csv, the
    same outcome a direct `planned_trial` of that row's top-k gives; metrics.json's sgt and causes count the
    rows; effgrasp-compare pairs two such runs' trials (here the planned command against plan=false)."""
    import json

    import numpy as np

    from effgrasp.compare import compare_runs, markdown
    from effgrasp.eval import evaluate
    from effgrasp.gripper import Gripper
    from effgrasp.predictions import TOPK_FILE, TRIAL_COLUMNS
    from effgrasp.synth.trials import CAUSES, NO_GRASP, planned_trial
    from effgrasp.synth.world import Camera, load_scene

    _, checkpoint = tiny_checkpoint
    common = [f"ckpt_path={checkpoint}", "data=synthetic", f"data.root={synthetic_root / 'test'}", "split=all",
              "sgt=true", "trainer.enable_progress_bar=false"]
    planned = evaluate(compose_config("eval", common, tmp_path / "planned"))
    evaluate(compose_config("eval", [*common, "gripper.plan=false"], tmp_path / "plain"))
    rows = read_predictions(tmp_path / "planned")
    assert list(rows[0])[-len(TRIAL_COLUMNS):] == list(TRIAL_COLUMNS) and len(rows) == 6
    figures = json.loads((tmp_path / "planned" / "metrics.json").read_text())["all"]
    assert figures["sgt"] == planned["all"]["sgt"] == sum(r["trial_success"] for r in rows) / 6
    assert sum(figures["sgt_causes"].values()) == 6 and set(figures["sgt_causes"]) <= {*CAUSES, NO_GRASP}
    topk: dict[str, list] = {}
    for line in (tmp_path / "planned" / TOPK_FILE).read_text().splitlines()[1:]:
        fields = line.split(",")
        topk.setdefault(fields[1], []).append([float(v) for v in fields[3:9]])
    for row in rows:
        direct = planned_trial(Path(row["path"]).parent, np.array(topk[row["path"]]), Gripper())
        assert (row["trial_cause"], row["trial_success"]) == (direct.cause, int(direct.success))
        assert row["trial_rank"] == (direct.rank + 1 if direct.cause != NO_GRASP else 0)
        # the CSV's grasps are rounded to 1/100 px: the profile's pixels may differ by one (one widening step)
        pixel = direct.depth_m / Camera.from_dict(load_scene(Path(row["path"]).parent)["camera"]).fx if direct.depth_m else 0
        assert (row["trial_opening_m"] == pytest.approx(direct.opening_m, abs=2 * pixel + 0.002)
                if direct.opening_m is not None else math.isnan(row["trial_opening_m"]))
        assert row["trial_rect_correct"] in (0, 1)
    result = compare_runs([tmp_path / "planned"], [tmp_path / "plain"])
    trials = result["trials"]["pooled"]
    assert trials["n"] == 6 and trials["correct_a"] == sum(r["trial_success"] for r in rows)
    assert result["pooled"]["only_a"] == result["pooled"]["only_b"] == 0  # the same top-1 rectangles
    assert "## Simulated grasp trials" in markdown(result) and "A trial success" in markdown(result)
