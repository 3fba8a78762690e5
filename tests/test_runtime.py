"""effgrasp/runtime.py and effgrasp/sessions.py without training: the ONNX Runtime fp32 session's options,
the runtime / precision / device rule, the sidecar format, and the one-line refusal when OpenVINO is absent."""

from __future__ import annotations

import importlib.util
import json
import sys

import numpy as np
import pytest
import torch

from effgrasp import runtime, sessions
from effgrasp.detector import GraspDetector
from effgrasp.errors import ConfigError, InputError
from effgrasp.models.baselines import GGCNN2
from effgrasp.precision import inference_precision
from effgrasp.representation import MAP_KEYS

HAS_OPENVINO = importlib.util.find_spec("openvino") is not None and importlib.util.find_spec("nncf") is not None
INFO = {"data": {"modality": "d", "output_size": 32}, "module": {"threshold": -10.0}, "pixel_scale_m": None}


def one_line(call) -> str:
    with pytest.raises(InputError) as caught:
        call()
    assert "\n" not in str(caught.value)
    return str(caught.value)


def test_onnx_session_has_no_spinning_threads_and_matches_eager():
    torch.manual_seed(0)
    net = GGCNN2(in_channels=1).eval()
    session = sessions.onnx_session(net, 1, 32, threads=1)
    options = session.get_session_options()
    assert options.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    assert options.intra_op_num_threads == 1 and options.inter_op_num_threads == 1
    image = torch.randn(2, 1, 32, 32)
    maps = sessions.OrtMaps(session)(image.numpy())
    with torch.no_grad():
        eager = net(image)
    assert list(maps) == list(MAP_KEYS)
    for name, value in maps.items():
        assert value.shape == (2, 1, 32, 32)
        np.testing.assert_allclose(value, eager[name].numpy(), atol=1e-4)


@pytest.mark.parametrize("runtime_name, precision, expected", [
    ("torch", None, None), ("torch", "bf16-mixed", "bf16-mixed"), ("torch", 32, "32-true"), ("torch", "bf16", "bf16-mixed"),
    ("onnxruntime", None, "fp32"), ("onnxruntime", "32-true", "fp32"), ("onnxruntime", 32, "fp32"),
    ("onnxruntime", "int8", "int8"), ("openvino", "32", "fp32"), ("openvino", 32, "fp32"), ("openvino", "int8", "int8")])
def test_check_runtime_names_what_runs(runtime_name, precision, expected):
    """``32`` is what Hydra makes of ``precision=32``: every runtime takes it as fp32 (issue 29, item 10)."""
    assert runtime.check_runtime(runtime_name, precision) == expected


@pytest.mark.parametrize("given, canonical", [(None, None), (32, "32-true"), ("32", "32-true"), ("32-true", "32-true"),
                                              (16, "16-mixed"), ("bf16", "bf16-mixed"), ("int8", "int8")])
def test_inference_precision_is_one_name(given, canonical):
    assert inference_precision(given) == canonical


@pytest.mark.parametrize("name", ["fp32", "int4", True])
def test_a_precision_no_check_knows_is_refused_by_every_check_alike(tmp_path, name):
    """The predict config check, the runtime check (each runtime) and the detector refuse the same names, with
    the same one-line ConfigError: they all read `inference_precision`'s name."""
    from compose import compose_config

    from effgrasp.checks import check_predict_config

    with pytest.raises(ConfigError, match=f"precision={name!r}"):
        check_predict_config(compose_config("predict", ["ckpt_path=x.ckpt", f"precision={str(name).lower()}"]))
    for runtime_name in runtime.RUNTIMES:
        with pytest.raises(ConfigError, match=f"precision={name!r}"):
            runtime.check_runtime(runtime_name, name)
        with pytest.raises(ConfigError, match=f"precision={name!r}"):
            GraspDetector(GGCNN2(in_channels=1).eval(), INFO, precision=name, runtime=runtime_name)


@pytest.mark.parametrize("runtime_name, precision, device, words", [
    ("tensorrt", None, "cpu", "runtime='tensorrt'"), ("torch", "int8", "cpu", "precision=int8 runs on"),
    ("onnxruntime", "16", "cpu", "runs fp32 on the CPU"), ("onnxruntime", "bf16-mixed", "cpu", "runs fp32 on the CPU"),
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
    assert runtime.write_sidecar(model, record) == tmp_path / "net.onnx.json"
    assert runtime.read_sidecar(model) == {"format": runtime.SIDECAR_FORMAT, **record}
    assert "no readable sidecar" in one_line(lambda: runtime.read_sidecar(tmp_path / "other.xml"))
    (tmp_path / "bad.onnx.json").write_text('{"format": "something else"}')
    assert "not an effgrasp quantised-model sidecar" in one_line(lambda: runtime.read_sidecar(tmp_path / "bad.onnx"))


def test_a_sidecar_of_another_runtime_is_refused(tmp_path):
    """A sidecar (the per-file name, or the shared ``net.json`` of earlier versions) that describes an OpenVINO
    model is not taken for ``net.onnx``: ONNX Runtime's file would run in OpenVINO (issue 29, item 9)."""
    record = {"format": runtime.SIDECAR_FORMAT, "runtime": "openvino", "precision": "int8", "info": INFO}
    (tmp_path / "net.json").write_text(json.dumps(record))
    assert "describes a runtime=openvino model (.xml file), not" in one_line(
        lambda: runtime.read_sidecar(tmp_path / "net.onnx"))
    assert runtime.read_sidecar(tmp_path / "net.xml")["runtime"] == "openvino"  # the legacy name, matching suffix
    (tmp_path / "net.onnx.json").write_text(json.dumps(record))
    assert "describes a runtime=openvino model" in one_line(lambda: runtime.read_sidecar(tmp_path / "net.onnx"))


@pytest.mark.skipif(not HAS_OPENVINO, reason="openvino / nncf not installed (the effgrasp[int8] extra)")
def test_both_runtimes_exported_to_one_name_keep_their_own_sidecar(tmp_path):
    """``out=net`` for ONNX Runtime, then for OpenVINO: ``net.onnx`` and ``net.xml`` each run in their own runtime."""
    torch.manual_seed(0)
    net = GGCNN2(in_channels=1).eval()
    inputs = torch.randn(4, 1, 32, 32).numpy()
    for runtime_name, suffix in runtime.INT8_SUFFIX.items():
        model = tmp_path / f"net{suffix}"
        detector = GraspDetector(net, INFO, runtime=runtime_name, precision="int8", calibration=inputs,
                                 quantized_to=model)
        detector.write_sidecar(model)
    for runtime_name, suffix in runtime.INT8_SUFFIX.items():
        loaded = GraspDetector.from_checkpoint(tmp_path / f"net{suffix}")
        assert loaded.runtime == runtime_name
        assert type(loaded.session) is (sessions.OrtMaps if runtime_name == "onnxruntime" else sessions.OpenVinoMaps)


def test_calibration_with_our_threads_gives_onnxruntimes_own_model(tmp_path):
    """`ort_calibration_ranges` (the thread count passed through) is ONNX Runtime's own calibration: the int8
    model is the one ``quantize_static`` writes when it calibrates by itself, initializer for initializer."""
    import onnx
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    torch.manual_seed(0)
    net = GGCNN2(in_channels=1).eval()
    inputs = torch.randn(6, 1, 32, 32).numpy()
    sessions.export_onnx(net, tmp_path / "net.onnx", 1, 32)
    ours = runtime.quantize_onnxruntime(tmp_path / "net.onnx", tmp_path / "ours.onnx", inputs, threads=1)

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.items = runtime.batches(inputs)

        def get_next(self):
            item = next(self.items, None)
            return None if item is None else {"image": item}

    quant_pre_process(str(tmp_path / "net.onnx"), str(tmp_path / "prepared.onnx"), skip_symbolic_shape=True)
    quantize_static(str(tmp_path / "prepared.onnx"), str(tmp_path / "theirs.onnx"), Reader(), quant_format=QuantFormat.QDQ,
                    per_channel=True, activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8)

    def initializers(path):
        return {i.name: onnx.numpy_helper.to_array(i) for i in onnx.load(str(path)).graph.initializer}

    a, b = initializers(ours), initializers(tmp_path / "theirs.onnx")
    assert a.keys() == b.keys() and any(name.endswith("_scale") for name in a)
    for name in a:  # a range may differ in its last bit (the convolutions ran on another thread count), and
        if np.issubdtype(a[name].dtype, np.integer):  # an int32 bias quantised with that scale by one level
            assert np.abs(a[name].astype(np.int64) - b[name]).max() <= 1, name
        else:
            np.testing.assert_allclose(a[name], b[name], rtol=1e-6, atol=0, err_msg=name)


class SpySession:
    """Records the intra-op thread count of every ONNX Runtime session that runs (`onnxruntime.InferenceSession`
    replaced by a subclass for the test)."""

    def __init__(self, monkeypatch):
        import onnxruntime as ort

        self.threads: list[int] = []
        spy = self

        class Session(ort.InferenceSession):
            def __init__(self, path, sess_options=None, *args, **kwargs):
                super().__init__(path, sess_options, *args, **kwargs)
                self.spy_threads = sess_options.intra_op_num_threads if sess_options is not None else 0

            def run(self, *args, **kwargs):
                spy.threads.append(self.spy_threads)
                return super().run(*args, **kwargs)

        monkeypatch.setattr(ort, "InferenceSession", Session)


def test_onnxruntime_quantisation_and_the_export_check_run_with_the_thread_count(monkeypatch, tmp_path):
    """ONNX Runtime's calibration and `effgrasp.export.check_onnx` run in sessions of ``threads`` (here 1)
    intra-op threads, not ORT's default of every core (which ignores ``OMP_NUM_THREADS``)."""
    from effgrasp.export import check_onnx

    torch.manual_seed(0)
    net = GGCNN2(in_channels=1).eval()
    sessions.export_onnx(net, tmp_path / "net.onnx", 1, 32)
    spy = SpySession(monkeypatch)
    runtime.quantize_onnxruntime(tmp_path / "net.onnx", tmp_path / "int8.onnx", torch.randn(3, 1, 32, 32).numpy(),
                                 threads=1)
    assert len(spy.threads) >= 3 and set(spy.threads) == {1}
    spy.threads.clear()
    check_onnx(net, tmp_path / "net.onnx", 1, 32, threads=1)
    assert spy.threads == [1]


@pytest.mark.skipif(not HAS_OPENVINO, reason="openvino / nncf not installed (the effgrasp[int8] extra)")
def test_nncf_quantisation_runs_with_the_thread_count(monkeypatch, tmp_path):
    """Every model NNCF compiles while quantising runs ``threads`` (here 1) inference threads."""
    import openvino as ov

    compiled_threads: list[int] = []
    compile_model = ov.Core.compile_model

    def spy(self, *args, **kwargs):
        compiled = compile_model(self, *args, **kwargs)
        compiled_threads.append(int(compiled.get_property("INFERENCE_NUM_THREADS")))
        return compiled

    monkeypatch.setattr(ov.Core, "compile_model", spy)
    torch.manual_seed(0)
    net = GGCNN2(in_channels=1).eval()
    sessions.export_onnx(net, tmp_path / "net.onnx", 1, 32)
    runtime.quantize_openvino(tmp_path / "net.onnx", tmp_path / "int8.xml", torch.randn(3, 1, 32, 32).numpy(), threads=1)
    assert compiled_threads and set(compiled_threads) == {1}
