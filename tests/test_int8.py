"""Static int8 (effgrasp/runtime.py) of a small net trained briefly on generated scenes: top-1 on held-out
generated scenes within 2 points of fp32 and q maps that agree (correlation >= 0.98), for each int8 runtime;
``effgrasp-export precision=int8`` with its sidecar, run back through the detector and ``effgrasp-predict``;
the cache next to the checkpoint. The OpenVINO cases are skipped where the ``effgrasp[int8]`` extra is absent.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from compose import compose_config

from effgrasp import runtime
from effgrasp.config import load_checkpoint
from effgrasp.decoding import decode, decode_settings
from effgrasp.detector import GraspDetector
from effgrasp.metrics import grasp_success

SIZE = 64
HAS_OPENVINO = importlib.util.find_spec("openvino") is not None and importlib.util.find_spec("nncf") is not None
INT8_RUNTIMES = ["onnxruntime", pytest.param("openvino", marks=pytest.mark.skipif(
    not HAS_OPENVINO, reason="openvino / nncf not installed (the effgrasp[int8] extra: pip install 'effgrasp[int8]')"))]


@pytest.fixture(scope="module")
def trained(synthetic_root, tmp_path_factory) -> Path:
    """``effgrasp_lite`` trained 20 epochs at 64 px on the shared generated train scenes; its last.ckpt."""
    from effgrasp.train import train

    out = tmp_path_factory.mktemp("int8_run")
    cfg = compose_config("train", [
        "data=synthetic", f"data.root={synthetic_root / 'train'}", "data.test_root=null", "model=effgrasp_lite",
        f"data.output_size={SIZE}", "data.batch_size=2", "data.augment=false", "module.optimizer.lr=0.004",
        "representation.T=8", "module.smooth_sigma=1.0", "trainer.max_epochs=20", "seed=0", "test=false",
        "~callbacks.progress_bar", "trainer.enable_progress_bar=false", "trainer.enable_model_summary=false"], out)
    train(cfg)
    return out / "checkpoints" / "last.ckpt"


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> dict[str, Path]:
    """Generated scenes apart from the training ones: 24 calibration scenes (train objects, randomised) and
    50 held-out scenes (train objects, new seeds: new piles and poses)."""
    from effgrasp.synth.generate import ensure_scenes

    root = tmp_path_factory.mktemp("int8_scenes")
    ensure_scenes(root / "calib", 24, res=128, seed=11, objects="train", randomize=True, progress=False)
    ensure_scenes(root / "heldout", 50, res=128, seed=12, objects="train", progress=False)
    return {"calib": root / "calib", "heldout": root / "heldout"}


def heldout_items(root: Path, info: dict) -> list[dict]:
    """The held-out scenes as the eval path reads them: network input and ground-truth polygons."""
    from effgrasp.data.jacquard import JacquardDataset

    dataset = JacquardDataset(root, output_size=SIZE, modality=info["data"]["modality"], cache=None,
                              depth_norm=info["data"].get("depth_norm", "mean"))
    return [dataset[index] for index in range(len(dataset))]


def top1_and_q(run, items: list[dict], info: dict) -> tuple[float, np.ndarray]:
    """``(top-1 success rate, all q maps flattened)`` of ``run(image (1, C, S, S) numpy) -> maps``."""
    settings = decode_settings(info.get("module", {}))
    hits, qs = [], []
    for item in items:
        maps = {k: torch.as_tensor(np.asarray(v)) for k, v in run(item["image"][None].numpy()).items()}
        grasps = decode(maps, k=1, **settings)[0]
        hits.append(bool(grasp_success(grasps, item["polygons"])[0]))
        qs.append(maps["q"].numpy().ravel())
    return float(np.mean(hits)), np.concatenate(qs)


@pytest.mark.parametrize("runtime_name", INT8_RUNTIMES)
def test_int8_keeps_top1_and_q_maps(trained, scenes, runtime_name):
    net, info = load_checkpoint(trained)
    inputs, described = runtime.synthetic_calibration(info["data"], scenes=24, seed=11, root=scenes["calib"])
    assert inputs.shape == (24, 4, SIZE, SIZE) and described["source"] == "synthetic"
    items = heldout_items(scenes["heldout"], info)

    def eager(image):
        with torch.no_grad():
            return net(torch.from_numpy(image))

    detector = GraspDetector(net, info, runtime=runtime_name, precision="int8", calibration=inputs)
    assert detector.precision == "int8" and detector.calibration["images"] == 24
    fp32_top1, fp32_q = top1_and_q(eager, items, info)
    int8_top1, int8_q = top1_and_q(detector.session, items, info)
    assert fp32_top1 >= 0.3, f"the tiny net did not learn (top-1 {fp32_top1:.2f}): the comparison would be empty"
    # int8 may move a few decisions either way; it must not lose more than one held-out image in 50 (on a host
    # without bf16 units onnxruntime's int8 gained two: 0.84 -> 0.88), and its q maps must follow fp32's
    assert int8_top1 >= fp32_top1 - 0.02 - 1e-9, (fp32_top1, int8_top1)
    assert np.corrcoef(fp32_q, int8_q)[0, 1] >= 0.98


@pytest.mark.parametrize("runtime_name", INT8_RUNTIMES)
def test_export_int8_sidecar_round_trips(trained, scenes, tmp_path, runtime_name):
    """effgrasp-export precision=int8 on user frames (calib=GLOB, RGB-D pairs) → model + sidecar; the detector
    and effgrasp-predict run the file with the checkpoint's input and decode settings."""
    from effgrasp.export import export
    from effgrasp.predict import predict

    calib = f"{scenes['calib']}/*/*_[Rp]*"  # *_RGB.png with *_perfect_depth.tiff
    cfg = compose_config("export", [f"ckpt_path={trained}", f"out={tmp_path / 'net_int8'}", "precision=int8",
                                    f"runtime={runtime_name}", f"calib='{calib}'"], tmp_path)
    result = export(cfg)
    model = Path(result["out"])
    assert model.suffix == runtime.INT8_SUFFIX[runtime_name] and model.is_file()
    assert result["q_correlation"] >= 0.98
    _, info = load_checkpoint(trained)
    record = json.loads((tmp_path / "net_int8.json").read_text())
    assert record["runtime"] == runtime_name and record["precision"] == "int8"
    assert record["info"]["data"] == {"modality": "rgbd", "output_size": SIZE,
                                      "depth_norm": info["data"].get("depth_norm", "mean")}
    assert record["info"]["module"] == decode_settings(info["module"])
    assert record["calibration"] == {"source": "frames", "images": 24}
    assert record["checkpoint"]["sha256"] == runtime.file_sha256(trained)
    loaded = GraspDetector.from_checkpoint(model, threshold=-10)
    assert (loaded.runtime, loaded.precision, loaded.modality, loaded.output_size) == (runtime_name, "int8", "rgbd", SIZE)
    assert loaded.decode_settings == {**decode_settings(info["module"]), "threshold": -10.0}
    scene = sorted(scenes["heldout"].glob("*/"))[0]
    rgb, depth = next(scene.glob("*_RGB.png")), next(scene.glob("*_perfect_depth.tiff"))
    records = predict(compose_config("predict", [f"ckpt_path={model}", f"rgb={rgb}", f"depth={depth}",
                                                 f"out={tmp_path / 'pred'}", "k=2", "threshold=-10"], tmp_path))
    assert len(records) == 2


def test_predict_quantises_a_checkpoint_on_load_and_caches_only_when_asked(trained, scenes, tmp_path, monkeypatch):
    """precision=int8 with a .ckpt: quantised on load (default synthetic calibration, here 8 scenes), nothing
    written next to the checkpoint unless cache_int8=true, and the cache reused while the checkpoint is the same."""
    from effgrasp.predict import predict

    monkeypatch.setenv("EFFGRASP_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(runtime, "CALIBRATION_SCENES", 8)
    ckpt = tmp_path / "weights" / "tiny.ckpt"
    ckpt.parent.mkdir()
    shutil.copy(trained, ckpt)
    scene = sorted(scenes["heldout"].glob("*/"))[1]
    frame = [f"rgb={next(scene.glob('*_RGB.png'))}", f"depth={next(scene.glob('*_perfect_depth.tiff'))}", "k=1",
             "threshold=-10", "runtime=onnxruntime", "precision=int8"]
    predict(compose_config("predict", [f"ckpt_path={ckpt}", *frame, f"out={tmp_path / 'a'}"], tmp_path))
    assert sorted(p.name for p in ckpt.parent.iterdir()) == ["tiny.ckpt"]
    predict(compose_config("predict", [f"ckpt_path={ckpt}", *frame, f"out={tmp_path / 'b'}", "cache_int8=true"],
                           tmp_path))
    cached = ckpt.parent / "tiny.onnxruntime-int8.onnx"
    assert cached.is_file() and runtime.read_sidecar(cached)["calibration"]["scenes"] == 8
    stamp = cached.stat().st_mtime_ns
    detector = GraspDetector.from_checkpoint(ckpt, runtime="onnxruntime", precision="int8", cache=True)
    assert cached.stat().st_mtime_ns == stamp and detector.calibration["scenes"] == 8  # reused, not redone
