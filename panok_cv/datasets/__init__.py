"""Bundled and simulated data: the Ladybug2 calibration room."""
from .room import ladybug2_room, simulate_room, write_room, read_room, room_files_text, Room, PointSet, \
    DEFAULT_SEED, LAYERS
from .simulator import CameraErrors, SimulatedHead, simulated_head
from .factory_head import FactoryHead, Drift, factory_head

__all__ = [n for n in dir() if not n.startswith("_")]
