"""OpenVINO sessions leave the process able to take a signal (the crash `make test` used to hide by splitting
the suite, docs/install.md).

OpenVINO's CPU plugin gives the thread that creates it an alternate signal stack of its own and, when it is
destroyed, unmaps it and puts back the stack it found only if its own is still the current one. Two plugins
(one per ``ov.Core``) released in the order they were made leave the thread on the first one's unmapped stack:
the next signal with a Python handler (torch's SIGCHLD handler once a loader has had workers, Ctrl-C's
SIGINT) kills the process with SIGSEGV and no Python traceback. Each check runs in a fresh interpreter, so a
failure kills that process, not the test session.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

HAS_OPENVINO = importlib.util.find_spec("openvino") is not None and importlib.util.find_spec("nncf") is not None
pytestmark = pytest.mark.skipif(not HAS_OPENVINO, reason="needs the effgrasp[int8] extra (openvino, nncf)")

# Prints the main thread's alternate signal stack ("mapped" when its memory is still mapped), after the steps
# given as the script's body, then takes a signal with a Python handler (SA_ONSTACK, as every Python handler).
PROBE = """
import ctypes, gc, os, signal, sys
from pathlib import Path
import numpy as np, torch
from effgrasp import runtime
from effgrasp.models.baselines import GGCNN2

class StackT(ctypes.Structure):
    _fields_ = [("ss_sp", ctypes.c_void_p), ("ss_flags", ctypes.c_int), ("ss_size", ctypes.c_size_t)]

def altstack_mapped():
    current = StackT()
    assert ctypes.CDLL(None).sigaltstack(None, ctypes.byref(current)) == 0
    sp = current.ss_sp or 0
    with open("/proc/self/maps") as maps:
        return any(int(lo, 16) <= sp < int(hi, 16) for lo, hi in (line.split()[0].split("-") for line in maps))

folder = sys.argv[1]
torch.manual_seed(0)
net = GGCNN2(in_channels=1).eval()
onnx = Path(folder) / "net.onnx"
runtime.export_onnx(net, onnx, 1, 32)
{steps}
gc.collect()
print("altstack", "mapped" if altstack_mapped() else "unmapped", flush=True)
signal.signal(signal.SIGUSR1, lambda *_: print("handled", flush=True))
os.kill(os.getpid(), signal.SIGUSR1)
"""


def probe(tmp_path: Path, steps: str) -> subprocess.CompletedProcess:
    script = PROBE.replace("{steps}", textwrap.dedent(steps).strip())
    return subprocess.run([sys.executable, "-X", "faulthandler", "-c", script, str(tmp_path)],
                          capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})


def test_two_sessions_released_in_creation_order_leave_a_mapped_signal_stack(tmp_path: Path) -> None:
    """Two `openvino_session`s released first-made first, as a test's or a notebook's locals are: the process
    still takes a signal (it died with SIGSEGV, return code -11, on OpenVINO's unmapped stack)."""
    done = probe(tmp_path, """
        image = np.random.default_rng(0).standard_normal((1, 1, 32, 32)).astype(np.float32)
        first = runtime.openvino_session(onnx, threads=1)
        second = runtime.openvino_session(onnx, threads=1)
        assert np.allclose(first(image)["q"], second(image)["q"])
        del first
        del second
    """)
    assert done.returncode == 0, f"return code {done.returncode}: {done.stdout[-500:]} {done.stderr[-2000:]}"
    assert done.stdout.splitlines()[-2:] == ["altstack mapped", "handled"]


def test_nncf_quantisation_then_a_session_leave_a_mapped_signal_stack(tmp_path: Path) -> None:
    """`quantize_openvino` (NNCF compiles the models it infers through `nncf_threads`) and then a session of
    the int8 model, released in creation order: the process still takes a signal."""
    done = probe(tmp_path, """
        inputs = np.random.default_rng(0).standard_normal((4, 1, 32, 32)).astype(np.float32)
        int8 = runtime.quantize_openvino(onnx, Path(folder) / "net.xml", inputs, threads=1)
        fp32 = runtime.openvino_session(onnx, threads=1)
        quantised = runtime.openvino_session(int8, threads=1)
        assert quantised(inputs[:1])["q"].shape == (1, 1, 32, 32)
        del fp32
        del quantised
    """)
    assert done.returncode == 0, f"return code {done.returncode}: {done.stdout[-500:]} {done.stderr[-2000:]}"
    assert done.stdout.splitlines()[-2:] == ["altstack mapped", "handled"]
