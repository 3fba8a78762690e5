"""``effgrasp-shard`` (Hydra, ``conf/shard.yaml``): a data config's dataset written once into litdata shards at
the training scale (`effgrasp.data.shards.write_shards`), for ``data.shards=DIR``.

    effgrasp-shard data=jacquard data.root=PATH out=DIR [num_workers=N] [chunk_bytes=32MB]

The readers are the data config's (``data.dataset``: reader class, crop, depth file; ``data.output_size``), built
with both colour and depth so that one folder serves every modality; ``data.test_root``, when set, becomes the
``test_root`` part.  Run again on an interrupted build's ``out``, it finishes that build with the ``num_workers`` and
``chunk_bytes`` recorded when it started (one logged line when the ones given now differ).  Bad input (a missing
root, a folder of other shards or settings) is one line and exit status 2.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import hydra
from hydra.utils import instantiate
from omegaconf import DictConfig

from effgrasp.config import CONF_DIR, run_entry_point
from effgrasp.workers import available_cores


def shard_readers(data: DictConfig) -> dict[str, Any]:
    """``{"root": reader, "test_root": reader}`` of a data config (test_root only when set), each reading rgb
    and depth, with the train transform's canvas settings and no cache."""
    factory = instantiate(data.dataset)
    common = dict(output_size=int(data.output_size), modality="rgbd", augment=True, cache=None, photometric=False)
    readers = {"root": factory(root=str(data.root), **common)}
    if data.get("test_root") not in (None, "", "null"):
        readers["test_root"] = factory(root=str(data.test_root), **common)
    return readers


def shard(cfg: DictConfig) -> dict[str, Any]:
    """``effgrasp-shard``'s task: write the shards, print one line per part; returns the folder's manifest."""
    from effgrasp.data.shards import write_shards

    workers = available_cores() if cfg.get("num_workers") in (None, "null") else int(cfg.num_workers)
    manifest = write_shards(shard_readers(cfg.data), cfg.out, num_workers=workers,
                            chunk_bytes=cfg.get("chunk_bytes", "32MB"), progress=bool(cfg.get("progress", True)))
    for part, record in manifest["parts"].items():
        folder = Path(cfg.out) / part
        size = sum(p.stat().st_size for p in folder.glob("*.bin"))
        print(f"{folder}: {record['samples']} samples, {size / 1e6:.1f} MB "
              f"({size / max(record['samples'], 1) / 1e6:.2f} MB per sample)")
    return manifest


@hydra.main(config_path=CONF_DIR, config_name="shard", version_base="1.3")
def main(cfg: DictConfig) -> None:
    """Console entry ``effgrasp-shard``: parses and runs :func:`shard` (bad input: one line, exit status 2)."""
    run_entry_point("effgrasp-shard", shard, cfg)


if __name__ == "__main__":
    main()
