"""Install and first run on other machines: ``make gpu-check`` (`experiments.gpu_check`) refuses without a
GPU, runs its steps end to end on the CPU (``--device cpu``) and writes its report; the Makefile's torch
switch (``CPU=1`` / ``TORCH_INDEX=URL``) reaches pip and the default command stays as it was."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from experiments.gpu_check import main, report_markdown, write_report

REPO = Path(__file__).resolve().parents[1]
TINY = ["--device", "cpu", "--steps", "6", "--warmup-steps", "0", "--scenes", "10", "--test-scenes", "4",
        "--res", "64", "--output-size", "64", "--model", "effgrasp_lite", "--batch-size", "2",
        "--num-workers", "0", "--infer-batch", "2"]


def test_refuses_without_a_gpu_in_one_line_before_any_work(tmp_path):
    """``CUDA_VISIBLE_DEVICES=""`` hides any GPU, so the refusal is the same on every machine."""
    out = tmp_path / "gpu-check"
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": "", "PYTHONWARNINGS": "ignore"}
    done = subprocess.run([sys.executable, "-m", "experiments.gpu_check", "--out", str(out)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [done.stderr.strip()], done.stderr
    assert done.stderr.startswith("gpu-check: error: no CUDA GPU visible")
    assert not out.exists()  # nothing generated or trained


def test_cpu_run_trains_detects_and_writes_the_report(tmp_path, capsys):
    out = tmp_path / "check"
    assert main([*TINY, "--out", str(out)]) == 0
    record = json.loads((out / "gpu_check.json").read_text())
    assert record["device"].startswith("CPU") and record["cuda"] == torch.version.cuda
    assert record["train"]["steps"] == 6  # --steps reached: max_steps, not the time cap
    assert record["train"]["images"] > 0 and record["train"]["images_per_s"] > 0
    assert record["inference"]["batch"] == 2 and record["inference"]["images_per_s"] > 0
    assert record["precision"] in ("bf16-mixed", "32-true")  # trainer=cpu's ${precision:cpu}
    assert 0.0 <= record["test_top1"] <= 1.0 and record["n"]["test"] == 4
    assert Path(record["checkpoint"]).is_file()
    markdown = (out / "gpu_check.md").read_text()
    assert f"| training images/s | {record['train']['images_per_s']:.1f} |" in markdown
    assert markdown in capsys.readouterr().out


def hand_record() -> dict:
    """A report record with round figures (what `gpu_check` returns on a GPU)."""
    return {"device": "NVIDIA H100 80GB HBM3", "torch": "2.13.0", "cuda": "13.0", "precision": "bf16-mixed",
            "model": "effgrasp", "params": 4671236, "output_size": 224, "batch_size": 16,
            "train": {"steps": 300, "images": 4000, "seconds": 8.0, "images_per_s": 500.0},
            "inference": {"images_per_s": 250.25, "batch": 8, "net_ms_per_batch": 3.125, "detect_grasps": 5,
                          "detect_best_score": 0.9, "detect_best_depth_m": 0.6, "precision": "bf16-mixed"},
            "val_top1": 0.875, "test_top1": None, "n": {"train": 136, "val": 24, "test": 40},
            "checkpoint": "x.ckpt", "seconds": 150.4, "command": "python -m experiments.gpu_check",
            "date": "2026-12-16 10:00", "commit": "0123456789abcdef"}


def test_report_rows_from_a_hand_written_record(tmp_path):
    record = hand_record()
    paths = write_report(record, tmp_path / "report")
    assert json.loads(paths["json"].read_text()) == record
    markdown = paths["md"].read_text()
    assert markdown == report_markdown(record)
    for row in ("| device | NVIDIA H100 80GB HBM3 |", "| precision (training, default) | bf16-mixed |",
                "| model | effgrasp (4,671,236 parameters), 224² input |", "| training images/s | 500.0 |",
                "| inference images/s (detect_batch of 8) | 250.2 |", "| network ms per batch (median) | 3.12 |",
                "| val top-1 (training objects) | 87.5 % |", "| test top-1 (unseen objects) | n/a |",
                "| wall time | 150 s |", "commit 0123456789ab."):
        assert row in markdown, row


def make_dry_run(*args: str) -> str:
    """The commands ``make -n -B`` would run (nothing is executed or installed)."""
    return subprocess.run(["make", "-n", "-B", *args], cwd=REPO, capture_output=True, text=True, check=True,
                          timeout=60).stdout


@pytest.mark.parametrize(("switch", "index"), [(None, None), ("CPU=1", "https://download.pytorch.org/whl/cpu"),
                                               ("TORCH_INDEX=https://example.org/whl", "https://example.org/whl")])
def test_makefile_torch_switch(switch, index):
    torch_line = next(line for line in make_dry_run("install", *([switch] if switch else [])).splitlines()
                      if "torch==2.13.0" in line)
    if index is None:  # the default: pip's own configuration chooses the index, as before the switch
        assert "--index-url" not in torch_line and "--extra-index-url" not in torch_line
    else:
        assert f"--index-url {index} --extra-index-url https://pypi.org/simple" in torch_line


def test_makefile_gpu_check_target():
    assert ".venv/bin/python -m experiments.gpu_check --out outputs/gpu-check" in make_dry_run("gpu-check")
