"""The paper's conventional image coordinate systems (docs/method.md step 9; docs/conventions.md).

- Photogrammetric image coordinates: origin at the image centre ((W-1)/2, (H-1)/2), x right, y UP, mm,
  with the Ladybug2 pixel size 0.00465 mm:  x = (u - (W-1)/2) s,  y = -(v - (H-1)/2) s.
- Cylindrical panoramic coordinates: the panorama wrapped, as it is, onto the cylinder of radius
  R = W s / (2 pi) mm about the head's vertical axis: (R sin lon, (v - (H-1)/2) s, R cos lon), head frame.
"""
import numpy as np

from .pano import lonlat_from_pano

PIXEL_SIZE_MM = 0.00465  # Sony ICX204AK, the Ladybug2 sensor (paper sec. 3)


def photo_from_pano(q_pano, image_size, pixel_size_mm=PIXEL_SIZE_MM):
    """(..., 2) pixels -> (..., 2) photogrammetric image coordinates [x, y] in mm (y up)."""
    w, h = image_size
    q = np.asarray(q_pano, dtype=np.float64)
    return np.stack([(q[..., 0] - (w - 1) / 2.0) * pixel_size_mm,
                     -(q[..., 1] - (h - 1) / 2.0) * pixel_size_mm], axis=-1)


def pano_from_photo(xy_mm, image_size, pixel_size_mm=PIXEL_SIZE_MM):
    """Inverse of :func:`photo_from_pano`."""
    w, h = image_size
    xy = np.asarray(xy_mm, dtype=np.float64)
    return np.stack([xy[..., 0] / pixel_size_mm + (w - 1) / 2.0,
                     -xy[..., 1] / pixel_size_mm + (h - 1) / 2.0], axis=-1)


def cylinder_from_pano(q_pano, image_size, pixel_size_mm=PIXEL_SIZE_MM):
    """(..., 2) pixels -> (..., 3) cylindrical panoramic coordinates in mm, head frame."""
    w, h = image_size
    q = np.asarray(q_pano, dtype=np.float64)
    lon = lonlat_from_pano(q, image_size)[..., 0]
    r = w * pixel_size_mm / (2.0 * np.pi)
    height = (q[..., 1] - (h - 1) / 2.0) * pixel_size_mm
    return np.stack([r * np.sin(lon), height, r * np.cos(lon)], axis=-1)
