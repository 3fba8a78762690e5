"""Accuracy against the Gaussian scale factor T, one line per sigma mode, like the paper's figure.

    python -m experiments.plot_scale_factor SWEEP_DIR [SWEEP_DIR ...] --out scale_factor.png
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from experiments import paper  # noqa: E402
from experiments.jobs import find_jobs  # noqa: E402
from experiments.tables import SIGMA_LABELS, scale_factor_cells  # noqa: E402


def plot_scale_factor(roots: Sequence[Path | str] | Mapping[str, Sequence[Path | str]], out: Path | str) -> Path:
    """Write a PNG of test top-1 accuracy (%) against T (log2 axis), mean with ± std error bars per sigma
    mode, and the paper's one reported point; returns the path.  ``roots``: sweep directories, or
    ``{panel title: sweep directories}`` for one panel per data source."""
    panels = dict(roots) if isinstance(roots, Mapping) else {"": list(roots)}
    figure, all_axes = plt.subplots(1, len(panels), figsize=(5.0 * len(panels), 3.6), dpi=120, squeeze=False)
    for axes, (title, dirs) in zip(all_axes[0], panels.items(), strict=True):
        _draw_panel(axes, scale_factor_cells(find_jobs(dirs)), title)
    figure.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out)
    plt.close(figure)
    return out


def _draw_panel(axes, cells: dict, title: str) -> None:
    """One panel: a line per sigma mode (mean ± std over runs) and the paper's point."""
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
    if title:
        axes.set_title(title, fontsize=9)
    axes.grid(True, alpha=0.3)
    axes.legend(fontsize=8)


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
