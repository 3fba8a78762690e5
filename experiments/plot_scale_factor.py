"""Accuracy against the Gaussian scale factor T, one line per sigma mode, like the paper's figure.

    python -m experiments.plot_scale_factor SWEEP_DIR [SWEEP_DIR ...] --out scale_factor.png
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from experiments import paper  # noqa: E402
from experiments.tables import SIGMA_LABELS, find_jobs, scale_factor_cells  # noqa: E402


def plot_scale_factor(roots: Sequence[Path | str], out: Path | str) -> Path:
    """Write a PNG of test top-1 accuracy (%) against T (log2 axis), mean with ± std error bars per sigma
    mode, and the paper's one reported point; returns the path."""
    cells = scale_factor_cells(find_jobs(roots))
    figure, axes = plt.subplots(figsize=(5.0, 3.6), dpi=120)
    for sigma in sorted({key[-1] for key in cells}):
        points = sorted((key[-2], cell) for key, cell in cells.items() if key[-1] == sigma and cell.mean is not None)
        if not points:
            continue
        ts = [t for t, _ in points]
        means = [cell.mean for _, cell in points]
        stds = [cell.std or 0.0 for _, cell in points]
        axes.errorbar(ts, means, yerr=stds, marker="o", capsize=3, label=f"ours, {SIGMA_LABELS.get(sigma, sigma)}")
    best_t, best_acc = paper.SCALE_FACTOR_BEST
    axes.plot([best_t], [best_acc], marker="*", markersize=12, linestyle="none", color="black",
              label="paper (only reported point)")
    axes.set_xscale("log", base=2)
    axes.set_xticks(list(paper.SCALE_FACTOR_VALUES), [str(t) for t in paper.SCALE_FACTOR_VALUES])
    axes.set_xlabel("scale factor T")
    axes.set_ylabel("test top-1 accuracy (%)")
    axes.grid(True, alpha=0.3)
    axes.legend(fontsize=8)
    figure.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out)
    plt.close(figure)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.plot_scale_factor", description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dirs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, default=Path("scale_factor.png"))
    args = parser.parse_args(argv)
    try:
        print(f"wrote {plot_scale_factor(args.sweep_dirs, args.out)}")
    except FileNotFoundError as err:
        print(f"plot_scale_factor: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
