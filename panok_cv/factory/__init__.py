"""Ladybug factory calibration files (the vendor SDK's ``ladybug.conf`` / ``*.cal``), read openly."""
from .calibration import read_ladybug_calibration, LadybugCalibration, FactoryCamera, PANOK_FROM_LADYBUG, euler_zyx
from .head_import import import_head

__all__ = ["read_ladybug_calibration", "LadybugCalibration", "FactoryCamera", "PANOK_FROM_LADYBUG", "euler_zyx",
           "import_head"]
