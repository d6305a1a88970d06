"""Pinhole camera model and rigid-pose helpers.

Conventions (dataset format v1, see ``docs/dataset.md``):

* Units are metres.
* Camera frame is OpenCV's: x right, y down, z forward (the optical axis).
* A pose ``T_world_cam`` is a (4, 4) camera-to-world rigid transform:
  ``X_world = T_world_cam @ X_cam``.
* Pixel coordinates are OpenCV's: the centre of the top-left pixel is
  ``(u, v) = (0, 0)``; pixel ``(i, j)`` (column i, row j) covers
  ``[i - 0.5, i + 0.5) x [j - 0.5, j + 0.5)``.  A projected point lands in
  pixel ``(round(u), round(v))``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from reconstruct.check import InputError


def make_K(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(3, 3) float64 camera matrix from focal lengths and principal point (pixels)."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform, exact in closed form."""
    T = np.asarray(T, dtype=np.float64)
    R = T[:3, :3]
    t = T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (n, 3) points; returns (n, 3) float64."""
    points = np.asarray(points, dtype=np.float64)
    return points @ T[:3, :3].T + T[:3, 3]


def project(points_cam: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project (n, 3) camera-frame points; returns ``(uv (n, 2), z (n,))``.

    ``uv`` is in OpenCV pixel coordinates; rows with ``z <= 0`` get NaN.
    """
    points_cam = np.asarray(points_cam, dtype=np.float64)
    z = points_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * points_cam[:, 0] / z + K[0, 2]
        v = K[1, 1] * points_cam[:, 1] / z + K[1, 2]
    uv = np.stack([u, v], axis=1)
    uv[z <= 0] = np.nan
    return uv, z


def project_world(
    points_world: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Project (n, 3) world points into a camera with pose ``T_world_cam``."""
    return project(transform(invert(T_world_cam), points_world), K)


def backproject_depth(depth: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Back-project a depth image into the camera frame.

    Parameters
    ----------
    depth : (h, w) float, metres along the optical axis; 0 or NaN = no data.
    K : (3, 3) camera matrix.

    Returns
    -------
    points : (n, 3) float64, camera frame, metres.
    pixels : (n, 2) int64, ``(row, col)`` of each point.
    """
    depth = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(depth) & (depth > 0)
    rows, cols = np.nonzero(valid)
    return backproject_pixels(rows, cols, depth[rows, cols], K), np.stack([rows, cols], axis=1)


def backproject_pixels(rows: np.ndarray, cols: np.ndarray, z: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame points of pixels at known depth: ``x = (col - cx) / fx * z``, ``y = (row - cy) / fy * z``.

    Parameters
    ----------
    rows, cols : (n,) int, pixel row and column (OpenCV: the top-left pixel centre is (0, 0)).
    z : (n,) float64, depth along the optical axis, metres.
    K : (3, 3) camera matrix (its skew is ignored).

    Returns
    -------
    (n, 3) float64, camera frame, metres.
    """
    x = (cols - K[0, 2]) / K[0, 0] * z
    y = (rows - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=1)


def rotation_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix from an axis-angle vector (radians), Rodrigues."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    theta = float(np.linalg.norm(rotvec))
    if theta < 1e-15:
        return np.eye(3)
    k = rotvec / theta
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * Kx + (1 - np.cos(theta)) * (Kx @ Kx)


def rotvec_from_rotation(R: np.ndarray) -> np.ndarray:
    """Axis-angle vector (radians) of a (3, 3) rotation matrix."""
    return Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_rotvec()


def rigid(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """(4, 4) rigid transform from a rotation and a translation."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = t
    return T


def small_transform(rotvec: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(4, 4) rigid transform from an axis-angle rotation (rad) and translation (m)."""
    return rigid(rotation_from_rotvec(rotvec), t)


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV camera-to-world pose at ``eye`` looking at ``target``.

    The camera's y axis (image down) points as close as possible to ``-up``.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    down = -np.asarray(up, dtype=np.float64)
    x = np.cross(down, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return rigid(np.stack([x, y, z], axis=1), eye)


def average_pose(T_a: np.ndarray, T_b: np.ndarray) -> np.ndarray:
    """The pose halfway between two rigid transforms (geodesic rotation mid-point)."""
    R_rel = T_a[:3, :3].T @ T_b[:3, :3]
    R_mid = T_a[:3, :3] @ rotation_from_rotvec(0.5 * rotvec_from_rotation(R_rel))
    return rigid(R_mid, 0.5 * (T_a[:3, 3] + T_b[:3, 3]))


def pose_difference(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (rad) difference between two camera poses.

    Translation is the distance between camera centres; rotation is the angle
    of ``R_true.T @ R_est``.
    """
    dt = float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    R = T_true[:3, :3].T @ T_est[:3, :3]
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    return dt, float(np.arccos(c))


def umeyama(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares rigid transform (no scale) ``T`` with ``dst ≈ T @ src``.

    src, dst : (n, 3) corresponding points, n >= 3 not collinear.
    Returns a (4, 4) float64 rigid transform (Kabsch/Umeyama, reflection-safe).
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    mu_s = src.mean(axis=0)
    mu_d = dst.mean(axis=0)
    H = (src - mu_s).T @ (dst - mu_d)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return rigid(R, mu_d - R @ mu_s)


def optical_axes_point(poses: np.ndarray) -> np.ndarray:
    """Least-squares point closest to every camera's optical axis (world, metres)."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for T in np.asarray(poses, dtype=np.float64):
        d = T[:3, 2] / np.linalg.norm(T[:3, 2])
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ T[:3, 3]
    return np.linalg.lstsq(A, b, rcond=None)[0]


def ring_axis(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis of a ring of cameras around an object: (point on it, unit direction).

    The point is `optical_axes_point`. The direction is the normal of the
    plane through the camera centres (their smallest principal direction)
    when they span a ring, oriented towards the cameras' mean up vector
    (-y of OpenCV cameras); when the centres do not span a plane clearly
    (an arc, a line, a single camera) it is the mean up vector itself.
    """
    P = np.asarray(poses, dtype=np.float64)
    up = -P[:, :3, 1].mean(axis=0)
    up = up / np.linalg.norm(up) if np.linalg.norm(up) > 0 else np.array([0.0, 0.0, 1.0])
    point = optical_axes_point(P)
    C = P[:, :3, 3] - P[:, :3, 3].mean(axis=0)
    if len(P) >= 3:
        _, s, Vt = np.linalg.svd(C, full_matrices=False)
        if len(s) == 3 and s[2] < 0.5 * s[1]:
            n = Vt[2]
            return point, n * (1.0 if n @ up >= 0 else -1.0)
    return point, up


# ------------------------------------------------------------------ working distance


def depth_range(poses: np.ndarray, *, rel_margin: float = 0.35) -> tuple[float, float]:
    """Depth interval (m) around the scene centre seen by every camera, +/- ``rel_margin``.

    The scene centre is :func:`optical_axes_point`; each camera's depth of it
    is taken, and the interval from the nearest to the farthest is widened by
    ``rel_margin`` of each end (the panicle extends around its centre).

    poses : (n, 4, 4) camera-to-world.  Returns ``(z_near, z_far)``, metres.
    """
    c = optical_axes_point(poses)
    z = np.array([(invert(T)[:3, :3] @ c + invert(T)[:3, 3])[2] for T in poses])
    z = z[z > 0]
    if len(z) == 0:
        raise InputError(
            "no camera looks towards the common scene centre; "
            "check the poses' convention (camera-to-world, OpenCV)"
        )
    return float(z.min() * (1 - rel_margin)), float(z.max() * (1 + rel_margin))
