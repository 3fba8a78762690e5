"""Shared pytest fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def data_root() -> Path:
    """Root of the real dataset samples: ``$EFFGRASP_DATA``, default ``<repo>/../shared/data``.

    Holds ``cornell/`` and ``jacquard/`` laid out as the datasets are distributed.  Tests that use it are
    skipped (with the path in the reason) when the folder is absent, as in a fresh clone.
    """
    root = Path(os.environ.get("EFFGRASP_DATA", REPO.parent / "shared" / "data"))
    if not root.is_dir():
        pytest.skip(f"real dataset samples not found at {root} (set EFFGRASP_DATA to their folder)")
    return root
