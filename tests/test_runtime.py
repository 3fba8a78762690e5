"""effgrasp/runtime.py without training: the ONNX Runtime fp32 session's options, the runtime / precision /
device rule, the sidecar format, and the one-line refusal when OpenVINO is absent."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import torch

from effgrasp import runtime
from effgrasp.detector import GraspDetector
from effgrasp.errors import InputError
from effgrasp.models.baselines import GGCNN2

INFO = {"data": {"modality": "d", "output_size": 32}, "module": {"threshold": -10.0}, "pixel_scale_m": None}


def one_line(call) -> str:
    with pytest.raises(InputError) as caught:
        call()
    assert "\n" not in str(caught.value)
    return str(caught.value)


def test_onnx_session_has_no_spinning_threads_and_matches_eager():
    torch.manual_seed(0)
    net = GGCNN2(in_channels=1).eval()
    session = runtime.onnx_session(net, 1, 32, threads=1)
    options = session.get_session_options()
    assert options.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    assert options.intra_op_num_threads == 1 and options.inter_op_num_threads == 1
    image = torch.randn(2, 1, 32, 32)
    maps = runtime.OrtMaps(session)(image.numpy())
    with torch.no_grad():
        eager = net(image)
    assert list(maps) == list(runtime.MAP_KEYS)
    for name, value in maps.items():
        assert value.shape == (2, 1, 32, 32)
        np.testing.assert_allclose(value, eager[name].numpy(), atol=1e-4)


@pytest.mark.parametrize("runtime_name, precision, expected", [
    ("torch", None, None), ("torch", "bf16-mixed", "bf16-mixed"), ("onnxruntime", None, "fp32"),
    ("onnxruntime", "32-true", "fp32"), ("onnxruntime", "int8", "int8"), ("openvino", "32", "fp32"),
    ("openvino", "int8", "int8")])
def test_check_runtime_names_what_runs(runtime_name, precision, expected):
    assert runtime.check_runtime(runtime_name, precision) == expected


@pytest.mark.parametrize("runtime_name, precision, device, words", [
    ("tensorrt", None, "cpu", "runtime='tensorrt'"), ("torch", "int8", "cpu", "precision=int8 runs on"),
    ("onnxruntime", "int4", "cpu", "runs fp32 on the CPU"), ("onnxruntime", "bf16-mixed", "cpu", "runs fp32 on the CPU"),
    ("onnxruntime", "int8", "cuda", "device=cuda"), ("openvino", None, "cuda:0", "device=cuda:0")])
def test_bad_runtime_precision_or_device_is_one_line(runtime_name, precision, device, words):
    assert words in one_line(lambda: runtime.check_runtime(runtime_name, precision, device))
    net = GGCNN2(in_channels=1).eval()
    assert words in one_line(lambda: GraspDetector(net, INFO, device=device, precision=precision, runtime=runtime_name))


def test_openvino_missing_is_one_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "openvino", None)  # import openvino raises ImportError
    net = GGCNN2(in_channels=1).eval()
    assert "pip install 'effgrasp[int8]'" in one_line(lambda: GraspDetector(net, INFO, runtime="openvino"))


def test_sidecar_round_trips_and_refuses_other_files(tmp_path):
    model = tmp_path / "net.onnx"
    record = {"runtime": "onnxruntime", "precision": "int8", "info": INFO, "calibration": {"images": 3}}
    assert runtime.write_sidecar(model, record) == tmp_path / "net.json"
    assert runtime.read_sidecar(model) == {"format": runtime.SIDECAR_FORMAT, **record}
    assert "no readable sidecar" in one_line(lambda: runtime.read_sidecar(tmp_path / "other.xml"))
    (tmp_path / "bad.json").write_text('{"format": "something else"}')
    assert "not an effgrasp quantised-model sidecar" in one_line(lambda: runtime.read_sidecar(tmp_path / "bad.onnx"))
