"""Named photometric augmentation presets for training on photographs.

A segmenter trained on one city in daylight must keep segmenting at night, in rain and
in snow: the conditions the localization queries are taken in (thesis Section 3.2; the
weak-supervision teacher sees only its labelled source). Geometry is never touched
here (the joint image + label transform adds its own rescale, crop and flip), so every
preset applies to the image alone and the label map stays exact.

- ``none``: nothing.
- ``colour``: the mild colour jitter semloc always used (``augment: true``).
- ``conditions``: appearance changes down to night levels — brightness, contrast and
  gamma (darkening to about a tenth of the light), hue/saturation shifts and colour
  temperature, grey, then one of fog, rain or snow, sensor noise, and blur.
"""

from __future__ import annotations

import albumentations as A

from semloc.errors import SemlocInputError

PRESETS = ("none", "colour", "conditions")


def photometric_steps(preset: str | bool) -> list[A.BasicTransform]:
    """The albumentations steps of ``preset`` (``True`` = ``colour``, ``False`` = ``none``)."""
    name = ("colour" if preset else "none") if isinstance(preset, bool) else preset
    if name == "none":
        return []
    if name == "colour":
        return [A.ColorJitter(0.3, 0.3, 0.2, 0.02, p=0.8)]
    if name == "conditions":
        return [
            A.RandomBrightnessContrast(brightness_limit=(-0.6, 0.3), contrast_limit=(-0.5, 0.3)),
            A.RandomGamma(gamma_limit=(70, 400), p=0.5),  # gamma 4 leaves ~10 % of mid-grey
            A.HueSaturationValue(hue_shift_limit=15, sat_shift_limit=40, val_shift_limit=20),
            A.PlanckianJitter(p=0.3),
            A.ToGray(p=0.1),
            A.OneOf(
                [
                    A.RandomFog(fog_coef_range=(0.2, 0.6), p=1.0),
                    A.RandomRain(rain_type="drizzle", brightness_coefficient=0.8, p=1.0),
                    A.RandomSnow(snow_point_range=(0.1, 0.3), brightness_coeff=1.8, p=1.0),
                ],
                p=0.4,
            ),
            A.OneOf([A.GaussNoise(std_range=(0.02, 0.08), p=1.0), A.ISONoise(p=1.0)], p=0.4),
            A.OneOf([A.MotionBlur(blur_limit=5, p=1.0), A.GaussianBlur(p=1.0)], p=0.3),
        ]
    raise SemlocInputError(f"augment: one of {', '.join(PRESETS)} (or true/false), got {preset!r}")
