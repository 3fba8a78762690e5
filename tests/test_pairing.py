"""The pairing of RGB and depth files in folders and globs (effgrasp/pairing.py): roles and keys by name,
an unpaired RGB file and two depth files of one key refused."""

from __future__ import annotations

from pathlib import Path

import pytest

from effgrasp.errors import InputError
from effgrasp.pairing import pair_inputs, split_role


def test_pairing_rule(tmp_path):
    assert split_role(Path("pcd0100r.png")) == ("rgb", "pcd0100")
    assert split_role(Path("pcd0100d.tiff")) == ("depth", "pcd0100")
    assert split_role(Path("0_a_RGB.png")) == ("rgb", "0_a")
    assert split_role(Path("0_a_perfect_depth.tiff")) == ("depth", "0_a")
    assert split_role(Path("frame_depth.png")) == ("depth", "frame")
    assert split_role(Path("frame.npy")) == ("depth", "frame")
    assert split_role(Path("0_a_mask.png"))[0] is None and split_role(Path("x_grasps.png"))[0] is None
    for name in ("a_rgb.png", "a_depth.png", "b_color.jpg", "b.npy", "c.png", "c_mask.png", "notes.txt"):
        (tmp_path / name).write_bytes(b"")
    with pytest.raises(InputError, match="c.png: no depth file pairs with it"):
        pair_inputs(str(tmp_path), str(tmp_path))
    (tmp_path / "c.png").unlink()
    pairs = pair_inputs(str(tmp_path), str(tmp_path))
    assert [(stem, r.name, d.name) for stem, r, d in pairs] == [("a_rgb", "a_rgb.png", "a_depth.png"),
                                                               ("b_color", "b_color.jpg", "b.npy")]
    (tmp_path / "b_depth.tiff").write_bytes(b"")
    with pytest.raises(InputError, match="select one depth file per image with a glob"):
        pair_inputs(str(tmp_path), str(tmp_path))
