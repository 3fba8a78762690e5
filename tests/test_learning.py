"""Learning works: a few hundred optimiser steps on one real Cornell sample drive its top-1 grasp to success
under the rectangle metric (the same loss, decoder and metric as training)."""

from __future__ import annotations

import pytest
import torch

from effgrasp.data.cornell import CornellDataset
from effgrasp.metrics import grasp_success
from effgrasp.models.effgrasp import EffGraspNet
from effgrasp.module import grasp_loss
from effgrasp.representation import GaussianEncoder, decode


@pytest.mark.slow
@pytest.mark.parametrize("mdafn", [True])
def test_overfit_one_real_cornell_sample(data_root, mdafn):
    torch.manual_seed(0)
    dataset = CornellDataset(root=data_root / "cornell", output_size=128, modality="rgbd",
                             representation=GaussianEncoder(T=16, sigma="pixels", max_width_px=150.0))
    item = dataset[0]
    image, target = item["image"][None], {k: item[k][None] for k in ("q", "cos", "sin", "width")}
    net = EffGraspNet(in_channels=4, width=0.25, mdafn=mdafn)
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-3)

    def top1_correct() -> bool:
        net.eval()
        with torch.no_grad():
            grasps = decode(net(image), k=1, max_width_px=150.0)[0]
        net.train()
        return bool(grasp_success(grasps, item["polygons"])[0])

    assert not top1_correct(), "an untrained net should not already succeed"
    losses = []
    for _ in range(300):
        terms = grasp_loss(net(image), target)
        optimiser.zero_grad()
        terms["loss"].backward()
        optimiser.step()
        losses.append(float(terms["loss"]))
    assert losses[-1] < 0.2 * losses[0]
    assert top1_correct()
