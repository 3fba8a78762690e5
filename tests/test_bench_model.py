"""benchmarks/bench_model.py times ONNX Runtime through the detector's own session (issue 21, bug 9)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch

import effgrasp.sessions
from effgrasp.models.baselines import GGCNN2

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_model.py"


def load_bench():
    spec = importlib.util.spec_from_file_location("bench_model", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_onnx_rows_time_the_session_the_detector_uses(monkeypatch):
    """`onnx_fn` builds its session with `effgrasp.sessions.onnx_session` (the detector's: no spinning threads),
    and what it times is that session's forward."""
    built = []
    real = effgrasp.sessions.onnx_session

    def spy(net, in_channels, size, threads=None):
        built.append((in_channels, size, threads))
        built.append(real(net, in_channels, size, threads))
        return built[-1]

    monkeypatch.setattr(effgrasp.sessions, "onnx_session", spy)
    torch.manual_seed(0)
    net = GGCNN2(in_channels=1).eval()
    run, error = load_bench().onnx_fn(net, torch.randn(1, 1, 32, 32), threads=1)
    assert built[0] == (1, 32, 1), built
    options = built[1].get_session_options()
    assert options.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    assert options.intra_op_num_threads == 1 and error < 1e-4
    assert len(run()) == 4
