"""One call turns RGB images into SD descriptors with the zoo models
(:func:`semloc.zoo.describe_semantic`), the very descriptors the localizer computes: real
demo bundles of zoo/."""

import numpy as np
import pytest
from PIL import Image

from semloc.data.images import load_rgb
from semloc.errors import SemlocInputError
from semloc.zoo import Localizer, describe_semantic, load
from semloc.zoo.cards import REPO_ZOO

SAMPLES = sorted((REPO_ZOO / "samples").glob("*.png"))


@pytest.fixture(scope="module")
def zoo_models():
    return load("deeplab-synthtown-small"), load("netvlad-sd-synthtown-small")


def test_describe_semantic_takes_every_image_form_and_is_the_localizers_sd(zoo_models):
    segmenter, sd = zoo_models
    path = SAMPLES[0]
    from_path = describe_semantic(segmenter, sd, path)
    assert from_path.shape == (1, sd.descriptor_dim) and from_path.dtype == np.float32
    np.testing.assert_array_equal(describe_semantic(segmenter, sd, Image.open(path)), from_path)
    np.testing.assert_array_equal(describe_semantic(segmenter, sd, load_rgb(path)), from_path)

    pair = describe_semantic(segmenter, sd, SAMPLES[:2])
    singles = np.concatenate([describe_semantic(segmenter, sd, p) for p in SAMPLES[:2]])
    np.testing.assert_allclose(pair, singles, atol=1e-6)
    stacked = np.stack([load_rgb(p) for p in SAMPLES[:2]])  # a (2, H, W, 3) batch
    np.testing.assert_array_equal(describe_semantic(segmenter, sd, stacked), pair)

    localizer = Localizer.load("localizer-synthtown-small")
    np.testing.assert_array_equal(localizer.describe(SAMPLES[:2])["sd"], pair)
    with pytest.raises(SemlocInputError, match="not a segmentation bundle"):
        describe_semantic(sd, sd, path)
    with pytest.raises(SemlocInputError, match="input.modality: expected segmentation"):
        describe_semantic(segmenter, localizer.models["ld"], path)
