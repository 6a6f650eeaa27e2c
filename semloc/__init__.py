"""semloc: image-based visual localization boosted by semantic segmentation."""

__version__ = "0.1.0"
