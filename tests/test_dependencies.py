"""Every runtime dependency in pyproject.toml is used by the package: imported by its code, named by one of its
configs (Hydra launcher plugins, Lightning loggers), or the decoder/exporter backend of a package it imports."""

from __future__ import annotations

import ast
import re
import tomllib
from pathlib import Path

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
# distributions another dependency needs for what the package does with it: (dependency, the package's use)
BACKENDS = {
    "imagecodecs": ("tifffile", "decodes Jacquard's LZW-compressed depth TIFFs"),
    "onnx": ("torch", "torch.onnx.export (effgrasp/export.py) builds and writes the graph with it"),
    "onnxscript": ("torch", "torch.onnx's exporter (effgrasp/export.py) imports it"),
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
            consumer, _ = BACKENDS[dist]
            assert consumer in imported, f"{dist} is kept for {consumer}, which the package no longer imports"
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
