import numpy as np
import pytest
import torch

from semloc.descriptors.handcrafted import (
    class_ratio_pyramid,
    class_ratio_pyramid_soft,
    descriptor_dim,
    resolve_classes,
)
from semloc.descriptors.thumbnail import grey_thumbnail
from semloc.errors import SemlocInputError

SKY, ROAD, VOID = 0, 3, 11


def _scene() -> np.ndarray:
    """4x4: top half sky, bottom-left road, bottom-right void."""
    lab = np.full((4, 4), SKY)
    lab[2:, :2] = ROAD
    lab[2:, 2:] = VOID
    return lab


def test_eq_3_1_hand_computed():
    sd = class_ratio_pyramid(_scene(), grids=(1, 2))
    assert sd.shape == (5 * 11,)
    cells = sd.reshape(5, 11)
    # whole image: 8/16 sky, 4/16 road; void counts as pixels but no class
    assert cells[0, SKY] == 0.5 and cells[0, ROAD] == 0.25 and cells[0].sum() == 0.75
    # 2x2 row-major: TL, TR all sky; BL all road; BR all void
    np.testing.assert_array_equal(cells[1:, SKY], [1, 1, 0, 0])
    np.testing.assert_array_equal(cells[1:, ROAD], [0, 0, 1, 0])
    assert cells[4].sum() == 0


def test_class_subsets_and_grids():
    # thesis Fig. 3.10 has 35 values for 7 classes; CamVid-11 merges Wall into Building
    assert descriptor_dim((1, 2), "thesis7") == 30
    assert descriptor_dim((1, 2, 3, 4, 8), None) == (1 + 4 + 9 + 16 + 64) * 11
    sd = class_ratio_pyramid(_scene(), grids=(1,), classes=["Road", "Sky"])
    np.testing.assert_array_equal(sd, [0.25, 0.5])
    with pytest.raises(SemlocInputError, match="unknown class 'Lamp'"):
        resolve_classes(["Lamp"])
    with pytest.raises(SemlocInputError, match="grid 5 not supported"):
        class_ratio_pyramid(_scene(), grids=(5,))


def test_soft_equals_hard_on_one_hot_and_is_differentiable():
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 11, size=(3, 12, 16))
    hard = class_ratio_pyramid(labels, grids=(1, 2, 3))
    onehot = torch.nn.functional.one_hot(torch.from_numpy(labels), 11).permute(0, 3, 1, 2).float()
    onehot.requires_grad_(True)
    soft = class_ratio_pyramid_soft(onehot, grids=(1, 2, 3))
    np.testing.assert_allclose(soft.detach().numpy(), hard, atol=1e-6)
    soft.sum().backward()
    assert onehot.grad is not None and onehot.grad.abs().sum() > 0


def test_thumbnail_is_unit_norm_and_brightness_invariant():
    rng = np.random.default_rng(1)
    img = rng.integers(0, 200, size=(48, 64, 3), dtype=np.uint8)
    a = grey_thumbnail(img)
    b = grey_thumbnail(img + 40)  # global brightness shift is removed by mean-centring
    assert a.shape == (32 * 24,)
    assert np.linalg.norm(a) == pytest.approx(1.0, abs=1e-5)
    assert float(a @ b) > 0.99


def test_thesis7_holds_the_named_classes_with_wall_inside_building():
    from semloc.descriptors.handcrafted import CLASS_SUBSETS, THESIS7_NAMES

    assert THESIS7_NAMES == ("Building", "Car", "Road", "Sidewalk", "Sky", "Tree", "Wall")
    assert set(CLASS_SUBSETS["thesis7"]) == {"Building", "Car", "Road", "Pavement", "Sky", "Tree"}
