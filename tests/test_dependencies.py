"""Every runtime dependency in pyproject.toml is used by the package: imported by its code, named by one of its
configs (Hydra launcher plugins, Lightning loggers), or the decoder/exporter backend of a package it imports."""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tifffile

REPO = Path(__file__).resolve().parents[1]
# distribution name -> the module its users import
MODULES = {"opencv-python-headless": "cv2", "hydra-core": "hydra", "pillow": "PIL", "pybullet": "pybullet"}
# distributions used through configs: the conf file and the text in it that selects them
CONFIG_USES = {
    "hydra-joblib-launcher": ("conf/launcher/joblib.yaml", "joblib"),
    "hydra-submitit-launcher": ("conf/launcher/submitit_slurm.yaml", "submitit_slurm"),
    "tensorboard": ("conf/logger/tensorboard.yaml", "TensorBoardLogger"),
    "wandb": ("conf/logger/wandb.yaml", "WandbLogger"),
}
# distributions another dependency needs for what the package does with it: (dependency, the package's use,
# a script doing that with effgrasp's own code: it must succeed, and fail with the distribution hidden).
# onnxscript is not here: effgrasp.export runs the TorchScript exporter (dynamo=False), which exports without
# it (checked: the export below succeeds with onnxscript hidden), so the pin in pyproject.toml is unused.
BACKENDS = {
    "imagecodecs": ("tifffile", "decodes Jacquard's LZW-compressed depth TIFFs",
                    "from effgrasp.data.files import read_depth_tiff; read_depth_tiff(Path(sys.argv[1]))"),
    "onnx": ("torch", "torch.onnx.export (effgrasp/sessions.py) builds and writes the graph with it",
             "from effgrasp.sessions import export_onnx; from effgrasp.models.baselines import GGCNN2; "
             "export_onnx(GGCNN2(in_channels=1).eval(), Path(sys.argv[1]).with_suffix('.onnx'), 1, 32)"),
}


# distributions pinned because another dependency declares them, not for the package's own use:
# (the dependency that declares them, why the pin)
DECLARED_BY = {
    "torchvision": ("litdata", "the build that pairs with torch 2.13.0, so that litdata's declaration pulls no "
                               "other torch (test_torchvision_pairs_with_torch_or_is_absent)"),
}


def runtime_dependencies() -> list[str]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    return [re.split(r"[=<>~!\[ ]", spec, maxsplit=1)[0].lower() for spec in project["dependencies"]]


def imported_top_level_modules() -> set[str]:
    """Top-level module names imported anywhere in effgrasp/ and experiments/ (function-level imports too)."""
    names: set[str] = set()
    for path in [*(REPO / "effgrasp").rglob("*.py"), *(REPO / "experiments").rglob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split(".")[0])
    return names


def test_every_runtime_dependency_is_used():
    imported = imported_top_level_modules()
    unused = []
    for dist in runtime_dependencies():
        module = MODULES.get(dist, dist.replace("-", "_"))
        if module in imported:
            continue
        if dist in CONFIG_USES:
            conf, text = CONFIG_USES[dist]
            assert text in (REPO / conf).read_text(), f"{dist}: {conf} no longer mentions {text}"
            continue
        if dist in BACKENDS:
            continue  # test_backend_is_what_its_use_needs runs the use with and without it
        if dist in DECLARED_BY:
            assert DECLARED_BY[dist][0] in runtime_dependencies(), f"{dist}: {DECLARED_BY[dist][0]} is no longer one"
            continue
        unused.append(dist)
    assert not unused, f"runtime dependencies the package does not use: {unused}"


def test_jacquard_depth_needs_imagecodecs(data_root):
    """The imagecodecs claim above: Jacquard's depth TIFFs are LZW-compressed (tifffile decodes LZW through it)."""
    import tifffile

    path = next((data_root / "jacquard").rglob("*_perfect_depth.tiff"))
    with tifffile.TiffFile(path) as tif:
        assert tif.pages[0].compression == tifffile.COMPRESSION.LZW
        assert tif.asarray().dtype.kind == "f"


def run_use(script: str, argument: Path, hidden: str | None) -> subprocess.CompletedProcess:
    """Run ``script`` in a child Python (``sys``, ``Path`` imported), with the module ``hidden`` unimportable."""
    block = f"sys.modules[{hidden!r}] = None; " if hidden else ""
    code = f"import sys; {block}from pathlib import Path; {script}"
    return subprocess.run([sys.executable, "-c", code, str(argument)], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})


@pytest.mark.parametrize("dist", sorted(BACKENDS))
def test_backend_is_what_its_use_needs(dist, tmp_path):
    """The use named for a backend works, and stops working when the backend cannot be imported."""
    consumer, use, script = BACKENDS[dist]
    assert consumer in imported_top_level_modules(), f"{dist} is kept for {consumer}, which the package does not import"
    sample = tmp_path / "depth.tiff"
    tifffile.imwrite(sample, np.full((8, 8), 0.6, np.float32), compression="lzw")  # as Jacquard stores depth
    with_it = run_use(script, sample, hidden=None)
    assert with_it.returncode == 0, with_it.stderr[-2000:]
    without = run_use(script, sample, hidden=dist)
    assert without.returncode != 0, f"{dist}: {use} works without it"
    assert dist in without.stderr, without.stderr[-2000:]


def test_torchvision_pairs_with_torch_or_is_absent():
    """torch is exactly 2.13.0; torchvision, which litdata declares, is the 0.28.0 that pairs with it and loads,
    or absent (make install removes a CUDA build that cannot load beside a CPU torch): never a broken install,
    which torchmetrics would import and fail on.  litdata, lightning and torchmetrics import either way."""
    import importlib.metadata as metadata

    import torch

    assert torch.__version__.split("+")[0] == "2.13.0"
    try:
        version = metadata.version("torchvision")
    except metadata.PackageNotFoundError:
        version = None
    code = "import torchvision, torchvision.ops; print(torchvision.__version__)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    if version is None:
        assert done.returncode != 0
    else:
        assert version.split("+")[0] == "0.28.0"
        assert done.returncode == 0, f"torchvision {version} is installed but cannot load: {done.stderr[-500:]}"
    loads = subprocess.run([sys.executable, "-c", "import litdata, lightning, torchmetrics, effgrasp.data.shards"],
                           capture_output=True, text=True, timeout=120)
    assert loads.returncode == 0, loads.stderr[-1000:]
