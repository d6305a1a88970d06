"""Undistort COLMAP cameras to a pinhole camera with OpenCV (``panicle import colmap``).

The dataset format has one pinhole ``K_left`` per panicle, so a model whose camera has
lens distortion is resampled once, at import, to a pinhole camera of the same image size:
:func:`undistortion` builds the pinhole camera matrix and the remap tables, and
:class:`Undistortion` applies them to photos (bilinear) and masks (nearest).

COLMAP's distortion models map onto OpenCV's distortion vector one to one (same
normalised coordinates, same polynomials; COLMAP ``src/colmap/sensor/models.h``):

========================  ====================================  ==========================
COLMAP model              parameters                            OpenCV ``dist``
========================  ====================================  ==========================
``SIMPLE_PINHOLE``        f, cx, cy                             none (copied, not resampled)
``PINHOLE``               fx, fy, cx, cy                        none (copied, not resampled)
``SIMPLE_RADIAL``         f, cx, cy, k                          (k, 0, 0, 0)
``RADIAL``                f, cx, cy, k1, k2                     (k1, k2, 0, 0)
``OPENCV``                fx, fy, cx, cy, k1, k2, p1, p2        (k1, k2, p1, p2)
``FULL_OPENCV``           fx, fy, cx, cy, k1, k2, p1, p2,       (k1, k2, p1, p2, k3, k4, k5, k6):
                          k3, k4, k5, k6                        OpenCV's rational model
========================  ====================================  ==========================

The fisheye models (``OPENCV_FISHEYE``, ``SIMPLE_RADIAL_FISHEYE``, ``RADIAL_FISHEYE``,
``THIN_PRISM_FISHEYE``, ``RAD_TAN_THIN_PRISM_FISHEYE``) and ``FOV`` are refused with one
line: a pinhole image of the same size cannot hold a fisheye's field of view without
either cropping most of it or wasting most pixels, and the choice belongs to the user
(COLMAP's ``image_undistorter`` makes it explicitly).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from reconstruct.check import DatasetError
from reconstruct.io.colmap_model import PIXEL_CENTRE_OFFSET, ColmapCamera, finite_params

PINHOLE_MODELS = ("SIMPLE_PINHOLE", "PINHOLE")
"""Models without distortion: their images are copied as they are."""
DISTORTED_MODELS = ("SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV")
"""Models with distortion that the importer undistorts."""
REFUSED_MODELS = (
    "OPENCV_FISHEYE",
    "SIMPLE_RADIAL_FISHEYE",
    "RADIAL_FISHEYE",
    "THIN_PRISM_FISHEYE",
    "RAD_TAN_THIN_PRISM_FISHEYE",
    "FOV",
)
"""Models refused with a message (see the module docstring)."""
FIELDS_OF_VIEW = ("full", "crop")
"""``full``: every photo pixel stays in the undistorted image (black where no photo pixel lands);
``crop``: only pixels with photo content (a larger focal length, nothing black)."""


def opencv_camera(camera: ColmapCamera, source: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """``(K (3, 3), dist)`` of a COLMAP camera in OpenCV's form and the dataset's pixel convention.

    ``dist`` is OpenCV's distortion vector (empty for pinhole models).  Unknown and refused
    models raise :class:`DatasetError` naming ``source`` (the cameras file or model folder).
    """
    model = camera.model
    if model in REFUSED_MODELS:
        raise DatasetError(
            f"{source}: camera {camera.camera_id} uses the {model} model, which is not supported "
            f"(supported: {', '.join(PINHOLE_MODELS + DISTORTED_MODELS)}); undistort it to PINHOLE first, "
            "e.g. with COLMAP's image_undistorter"
        )
    if model not in PINHOLE_MODELS + DISTORTED_MODELS:
        raise DatasetError(f"{source}: camera {camera.camera_id}: unknown camera model {model!r}")
    p = finite_params(camera, source)
    if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        fx = fy = p[0]
        cx, cy = p[1], p[2]
        radial = list(p[3:])  # none, (k,) or (k1, k2)
        dist = (radial + [0.0, 0.0, 0.0, 0.0])[:4] if radial else []
    else:
        fx, fy, cx, cy = p[:4]
        dist = list(p[4:])
    K = np.array([[fx, 0.0, cx - PIXEL_CENTRE_OFFSET], [0.0, fy, cy - PIXEL_CENTRE_OFFSET], [0.0, 0.0, 1.0]])
    return K, np.asarray(dist, dtype=np.float64)


@dataclass(frozen=True)
class Undistortion:
    """The pinhole camera a photo is resampled to, and how.

    K : (3, 3) float64 pinhole camera matrix of the undistorted images (dataset convention).
    size : (height, width) of source and undistorted images (the same).
    maps : ``(map_x, map_y)`` float32 (height, width): for each undistorted pixel the
        photo pixel it samples; None for pinhole models (the photo is used as it is).
    """

    K: np.ndarray
    size: tuple[int, int]
    maps: tuple[np.ndarray, np.ndarray] | None

    @property
    def resamples(self) -> bool:
        """True when photos are resampled (a distorted model)."""
        return self.maps is not None

    def image(self, img: np.ndarray) -> np.ndarray:
        """The undistorted photo (bilinear; black where no photo pixel lands)."""
        if self.maps is None:
            return img
        return cv2.remap(img, *self.maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def mask(self, mask: np.ndarray) -> np.ndarray:
        """The undistorted mask (nearest neighbour, so labels stay labels; 0 outside the photo)."""
        if self.maps is None:
            return mask
        return cv2.remap(mask, *self.maps, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def undistortion(camera: ColmapCamera, source: Path | str, *, field_of_view: str = "full") -> Undistortion:
    """The :class:`Undistortion` of a COLMAP camera to a pinhole camera of the same image size.

    Parameters
    ----------
    camera : the model's camera.
    source : the file or folder named in messages.
    field_of_view : ``full`` or ``crop`` (:data:`FIELDS_OF_VIEW`); OpenCV's
        ``getOptimalNewCameraMatrix`` with ``alpha`` 1 or 0.
    """
    if field_of_view not in FIELDS_OF_VIEW:
        raise DatasetError(f"field of view must be one of {', '.join(FIELDS_OF_VIEW)}; got {field_of_view!r}")
    K, dist = opencv_camera(camera, source)
    size = (camera.height, camera.width)
    if camera.width <= 0 or camera.height <= 0:
        raise DatasetError(
            f"{source}: camera {camera.camera_id} has image size {camera.width}x{camera.height}"
        )
    if dist.size == 0 or not np.any(dist):
        return Undistortion(K, size, None)
    wh = (camera.width, camera.height)
    alpha = 1.0 if field_of_view == "full" else 0.0
    K_new, _ = cv2.getOptimalNewCameraMatrix(K, dist, wh, alpha, wh)
    if not np.all(np.isfinite(K_new)) or K_new[0, 0] <= 0 or K_new[1, 1] <= 0:
        raise DatasetError(
            f"{source}: camera {camera.camera_id}: OpenCV finds no pinhole camera for distortion "
            f"{dist.tolist()} (parameters out of range?)"
        )
    map_x, map_y = cv2.initUndistortRectifyMap(K, dist, None, K_new, wh, cv2.CV_32FC1)
    return Undistortion(np.asarray(K_new, dtype=np.float64), size, (map_x, map_y))
