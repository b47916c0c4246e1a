"""The random streams draw today's exact numbers (every README figure depends on them)."""

import numpy as np
import pytest
import torch

from bagbc import streams
from bagbc.data import BootstrapSampler
from bagbc.envs.cabinets import generate
from bagbc.model.ensemble import diversity_basis


def test_init_streams():
    gens = streams.init_generators(3, 2, offset=1)
    assert [float(torch.rand(1, generator=g)) for g in gens] == pytest.approx([0.5775595307350159, 0.8097562789916992], abs=0)


def test_diversity_basis_stream():
    assert diversity_basis(4, 3, 1)[0].tolist() == pytest.approx(
        [-0.7439340353012085, -0.321930468082428, 0.23501095175743103, -0.5363699793815613], abs=1e-7)


def test_bootstrap_and_epoch_order_streams():
    s = BootstrapSampler(np.arange(10), 2, 3, member_offset=1)
    assert s.resamples[0].tolist() == [4, 9, 9, 8, 0, 0, 6, 3, 7, 7]
    assert s.indices(7, 4).tolist() == [[8, 4, 4, 8], [3, 2, 3, 2]]


def test_augmentation_and_evaluation_streams():
    assert float(torch.rand(1, generator=streams.augmentation_generator(3, 5, 2))) == 0.5410580635070801
    g = torch.Generator()
    g.manual_seed(streams.evaluation_sampling_seed(11))
    assert float(torch.rand(1, generator=g)) == 0.6844311952590942


def test_cabinet_geometry():
    c = generate(3, "drawer")
    assert (c.width, c.height, c.depth, c.plinth) == (0.432947511665054, 0.42532294302954265, 0.28958397360116106,
                                                      0.07286181828841137)
    assert len(c.parts) == 2 and c.parts[1].center[2] == 0.3342076618442598
    assert c.parts[0].handle.kind == "knob" and c.parts[0].handle.length == 0.02579102840862663
    assert (c.joint_range, c.damping, c.friction) == (0.20275520520339368, 5.715074684185176, 0.05587340284571072)
    d = generate(5, "door")
    assert [p.hinge for p in d.parts] == ["left", "right"]
    assert (d.width, d.joint_range) == (0.5257293343493494, 1.38654436140063)
    assert d.parts[1].handle.kind == "bar" and d.parts[1].handle.y_offset == 0.12679002731259037
