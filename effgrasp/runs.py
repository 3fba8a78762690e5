"""Small helpers that the training and evaluation entry points share (so that neither imports the other).

- `instantiate_group`: the ``callbacks`` / ``logger`` config groups (a dict of configs) → a list of objects;
- `stage_figures`: Lightning's ``validate`` / ``test`` result rows → the ``metrics.json`` figures of a part.
"""

from __future__ import annotations

from hydra.utils import instantiate
from omegaconf import DictConfig


def instantiate_group(cfg: DictConfig | None) -> list:
    """Instantiate every entry of a dict-of-configs group (``callbacks``, ``logger``); entries set to
    null are skipped, and a null or empty group gives []."""
    if not cfg:
        return []
    return [instantiate(node) for node in cfg.values() if node is not None and "_target_" in node]


def stage_figures(results: list[dict], stage: str) -> dict[str, float]:
    """``[{"val/acc": …, "val/acc_topk": …, "val/loss": …}]`` → ``{"acc": …, "acc_topk": …, "loss": …}``."""
    merged: dict[str, float] = {}
    for row in results:
        merged.update(row)
    prefix = f"{stage}/"
    wanted = ("acc", "acc_topk", "loss")
    return {key: float(merged[prefix + key]) for key in wanted if prefix + key in merged}
