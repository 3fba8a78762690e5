"""Today's ``decode`` against the 318-line decoder it replaced (commit 90cf5e5), same maps, same run.

The replaced decoder is read from git history (``git show 90cf5e5:effgrasp/representation.py``) into a
temporary module, so no copy of it lives in the tree; the input is ``bench_core``'s decoder batch (8 maps
of 300², Gaussian targets of 100 random grasps plus noise, so that there are many peaks), k = 5, smooth
sigma 2, one thread.  The two are timed alternately, ``--rounds`` rounds of ``--repeats`` calls each, and
the ratio is the median of the per-round ratios (robust to the host's speed drifting between rounds).
Issue 12 asks for ``new / old <= 1.2``.  Run on a quiet machine (1-minute load below 0.5), alone.

Usage: ``python benchmarks/bench_decoder.py [--rounds 7] [--repeats 20]``
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from effgrasp.decoding import decode  # noqa: E402
from effgrasp.geometry import grasps_to_polygons  # noqa: E402
from effgrasp.representation import encode_gaussian  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run_all import wait_for_quiet  # noqa: E402, I001  (benchmarks/ is not a package)

REPO = Path(__file__).resolve().parents[1]
OLD_COMMIT = "90cf5e5"


def old_decode():
    """``decode`` of effgrasp/representation.py at ``OLD_COMMIT``, imported from git history."""
    source = subprocess.run(
        ["git", "-C", str(REPO), "show", f"{OLD_COMMIT}:effgrasp/representation.py"],
        check=True, capture_output=True, text=True,
    ).stdout
    path = Path(tempfile.mkdtemp()) / "old_representation.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("old_representation", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module.decode


def decoder_batch(seed: int = 0) -> dict[str, torch.Tensor]:
    """bench_core's batch: 8 × (1, 300, 300) maps of 100 random grasps each, q plus U(0, 0.05) noise."""
    rng = np.random.default_rng(seed)

    def grasps(n: int) -> torch.Tensor:
        return torch.tensor(np.stack([rng.uniform(10, 290, n), rng.uniform(10, 290, n), rng.uniform(-1.5, 1.5, n),
                                      rng.uniform(20, 80, n), rng.uniform(8, 30, n)], 1), dtype=torch.float32)

    maps = [encode_gaussian(grasps_to_polygons(grasps(100)).float(), (300, 300)) for _ in range(8)]
    batch = {key: torch.stack([m[key] for m in maps])[:, None] for key in ("q", "cos", "sin", "width")}
    batch["q"] = batch["q"] + 0.05 * torch.rand(batch["q"].shape, generator=torch.Generator().manual_seed(seed))
    return batch


def ms_per_image(fn, batch: dict, repeats: int) -> float:
    fn(batch, k=5)
    start = time.perf_counter()
    for _ in range(repeats):
        fn(batch, k=5)
    return (time.perf_counter() - start) * 1000 / repeats / batch["q"].shape[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(1)
    load = wait_for_quiet(300.0)
    batch, previous = decoder_batch(), old_decode()
    new_top, old_top = decode(batch, k=5), previous(batch, k=5)
    same = torch.equal(new_top[:, :, :2], old_top[:, :, :2])
    new_ms, old_ms = [], []
    for _ in range(args.rounds):
        old_ms.append(ms_per_image(previous, batch, args.repeats))
        new_ms.append(ms_per_image(decode, batch, args.repeats))
    ratios = np.array(new_ms) / np.array(old_ms)
    print(f"1-minute load before: {load:.2f}{'' if load < 0.5 else ' (BUSY: figures not valid)'}")
    print(f"decode now:            {np.median(new_ms):.2f} ms/image (median of {args.rounds} rounds)")
    print(f"decode at {OLD_COMMIT}:      {np.median(old_ms):.2f} ms/image")
    print(f"now / {OLD_COMMIT}: {np.median(ratios):.2f}× (rounds {ratios.min():.2f}–{ratios.max():.2f}); "
          f"same top-5 peak pixels: {same}; goal <= 1.2×: {'met' if np.median(ratios) <= 1.2 else 'NOT met'}")


if __name__ == "__main__":
    main()
