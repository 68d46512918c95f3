"""mrcal baselines and .cameramodel export/import (see panok_adapters.mrcal.cameramodel)."""
from .cameramodel import to_cameramodel, from_cameramodel, write_cameramodel

__all__ = ["to_cameramodel", "from_cameramodel", "write_cameramodel"]
