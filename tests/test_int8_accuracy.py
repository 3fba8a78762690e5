"""`experiments.int8_accuracy` on a tiny checkpoint and a few generated scenes: per-image booleans for every
network in one image order, fp32's count equal to what ``effgrasp-eval split=all`` reports for the same images,
and the same-grasp rule on hand-made rows."""

from __future__ import annotations

import json
import math

from test_detector import bar_scenes, tiny_checkpoint

from effgrasp import runtime
from effgrasp.eval import evaluate_all
from experiments import int8_accuracy


def test_same_grasp_rule():
    row = [100.0, 50.0, 0.3, 40.0, 20.0, 0.9]
    assert int8_accuracy.same_grasp(row, [103.0, 54.0, 0.3 + math.radians(14), 30.0, 15.0, 0.5])  # 5 px, 14 deg
    assert not int8_accuracy.same_grasp(row, [104.0, 54.0, 0.3, 40.0, 20.0, 0.9])  # 5.7 px
    assert not int8_accuracy.same_grasp(row, [100.0, 50.0, 0.3 + math.radians(16), 40.0, 20.0, 0.9])
    assert int8_accuracy.same_grasp(row, [100.0, 50.0, 0.3 + math.pi, 40.0, 20.0, 0.9])  # angles modulo pi
    empty = [0.0] * 6
    assert int8_accuracy.same_grasp(empty, empty) and not int8_accuracy.same_grasp(row, empty)
    # no grasp is among the top 5 only of an image where fp32 found none either
    assert not int8_accuracy.in_top(empty, [row, empty, empty]) and int8_accuracy.in_top(empty, [empty, empty])
    assert int8_accuracy.in_top(row, [[0.0, 0.0, 0.0, 1.0, 1.0, 0.95], row, empty])


def test_per_image_record_and_fp32_matches_eval(tmp_path, monkeypatch):
    monkeypatch.setenv("EFFGRASP_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(runtime, "CALIBRATION_SCENES", 4)
    from effgrasp.synth.generate import generate_scenes

    bar_scenes(tmp_path / "bars", count=6)
    ckpt = tiny_checkpoint(tmp_path, tmp_path / "bars")
    scenes = generate_scenes(tmp_path / "test", 6, res=96, seed=5, objects="test", randomize=True, progress=False)
    record = int8_accuracy.main([str(ckpt), "--synthetic", str(scenes[0].parent), "--runtimes", "onnxruntime",
                                 "--out", str(tmp_path / "out")])
    saved = json.loads((tmp_path / "out" / "int8_accuracy.json").read_text())
    assert saved["results"] == json.loads(json.dumps(record["results"]))
    result = saved["results"]["synthetic test"]
    label = f"onnxruntime int8 ({runtime.CALIBRATION_VIEW})"
    assert list(result["per_image"]) == ["fp32", label]
    assert len(result["paths"]) == 6 and len(set(result["paths"])) == 6
    assert set(result["per_image"][label]) == {"correct", "same_top1", "in_fp32_top5"}
    assert [len(result["rows"][name]) for name in ("fp32", label)] == [6, 6]
    assert all(len(image) == int8_accuracy.TOP_K and len(image[0]) == 6 for image in result["rows"][label])
    for flags in [*result["per_image"]["fp32"].values(), *result["per_image"][label].values()]:
        assert len(flags) == 6 and all(isinstance(flag, bool) for flag in flags)
    assert all(top5 or not same for same, top5 in zip(result["per_image"][label]["same_top1"],
                                                       result["per_image"][label]["in_fp32_top5"], strict=True))
    assert saved["calibration"][runtime.CALIBRATION_VIEW]["scenes"] == 4
    # fp32's per-image correctness is effgrasp-eval's figure on the same images
    overrides = ["data=synthetic", f"data.root={scenes[0].parent}", "data.test_root=null", "data.dataset.depth=stereo"]
    evaluated = evaluate_all(ckpt, overrides, tmp_path / "eval")
    assert sum(result["per_image"]["fp32"]["correct"]) == evaluated["correct"] and evaluated["n"] == 6
    assert "int8 top-1 among fp32's top 5" in (tmp_path / "out" / "int8_accuracy.md").read_text()


def test_scenes_under_out_are_replaced_only_with_regenerate(tmp_path, monkeypatch):
    """``<out>/synthetic-test`` holding other scenes (a folder the user passed as --out) is refused in one line,
    its scenes kept; ``--regenerate`` replaces them with the built-in set."""
    import pytest

    from effgrasp.errors import DatasetError
    from effgrasp.synth.generate import MANIFEST, generate_scenes, scene_folders

    theirs = tmp_path / "out" / "synthetic-test"
    generate_scenes(theirs, 2, res=64, seed=9, objects="test", progress=False)
    before = sorted(p.name for p in scene_folders(theirs))
    argv = [str(tmp_path / "unused.ckpt"), "--synthetic-scenes", "2", "--out", str(tmp_path / "out")]
    with pytest.raises(DatasetError, match="--regenerate") as refused:
        int8_accuracy.main(argv)
    assert str(theirs) in str(refused.value) and "\n" not in str(refused.value)
    assert sorted(p.name for p in scene_folders(theirs)) == before and not (theirs / MANIFEST).exists()

    class Measured(Exception):
        pass

    def measure(*args, **kwargs):
        raise Measured

    monkeypatch.setattr(int8_accuracy, "measure", measure)
    with pytest.raises(Measured):
        int8_accuracy.main([*argv, "--regenerate"])
    manifest = json.loads((theirs / MANIFEST).read_text())
    assert manifest["seed"] == int8_accuracy.SYNTHETIC_SEED and len(scene_folders(theirs)) == 2
