"""Regenerate the bundled room files (panok_cv/datasets/data/ladybug2-room) from the default seed.

tests/test_datasets.py checks that the shipped files equal what this writes, byte for byte.
"""
from pathlib import Path

from panok_cv.datasets import simulate_room, write_room, DEFAULT_SEED

folder = Path(__file__).resolve().parents[1] / "panok_cv" / "datasets" / "data" / "ladybug2-room"
write_room(simulate_room(DEFAULT_SEED), folder)
print(f"wrote {folder}")
