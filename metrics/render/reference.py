"""The ``numpy`` back end: a plain float64 projector, the reference the fast back ends are tested against.

It transcribes the contract of :mod:`metrics.render.base` directly: project every point
in float64, drop those behind the near plane or with their centre pixel outside the image,
write every point's k x k square explicitly, and keep the nearest point per pixel with a
lexicographic sort (pixel, then depth, then point index).  The tests keep their own naive
per-point loop as a second oracle.
"""

from __future__ import annotations

import numpy as np

from metrics.render.base import NEAR_M, PreparedCloud, Render, Renderer, camera_frame


class NumpyRenderer(Renderer):
    """Plain float64 projector with explicit k x k squares (the reference back end)."""

    name = "numpy"

    def _render(self, cloud: PreparedCloud, K: np.ndarray, T: np.ndarray, w: int, h: int) -> Render:
        """Project, write the squares, keep the nearest per pixel (see the module docstring)."""
        k = self.point_size
        rgb = np.zeros((h, w, 3), np.uint8)
        depth = np.zeros((h, w), np.float32)
        pc = camera_frame(cloud.points, T)
        z = pc[:, 2]
        front = z > NEAR_M
        idx = np.nonzero(front)[0]
        zf = z[idx]
        u = K[0, 0] * pc[idx, 0] / zf + K[0, 2]
        v = K[1, 1] * pc[idx, 1] / zf + K[1, 2]
        inside = (
            (np.floor(u + 0.5) >= 0)
            & (np.floor(u + 0.5) < w)
            & (np.floor(v + 0.5) >= 0)
            & (np.floor(v + 0.5) < h)
        )
        idx, zf, u, v = idx[inside], zf[inside], u[inside], v[inside]
        au = np.floor(u + k / 2.0).astype(np.int64)  # last covered column
        av = np.floor(v + k / 2.0).astype(np.int64)  # last covered row
        cols, rows, zs, ids = [], [], [], []
        for dy in range(k):
            for dx in range(k):
                cc, rr = au - dx, av - dy
                ok = (cc >= 0) & (cc < w) & (rr >= 0) & (rr < h)
                cols.append(cc[ok])
                rows.append(rr[ok])
                zs.append(zf[ok])
                ids.append(idx[ok])
        if not ids or sum(len(i) for i in ids) == 0:
            return Render(rgb, depth)
        cols_a, rows_a = np.concatenate(cols), np.concatenate(rows)
        zs_a, ids_a = np.concatenate(zs), np.concatenate(ids)
        pix = rows_a * w + cols_a
        order = np.lexsort((ids_a, zs_a, pix))  # by pixel, then depth, then point index
        pix_s = pix[order]
        first = np.ones(len(order), bool)
        first[1:] = pix_s[1:] != pix_s[:-1]
        win = order[first]
        flat_rgb = rgb.reshape(-1, 3)
        flat_depth = depth.reshape(-1)
        flat_rgb[pix[win]] = cloud.colors[ids_a[win]]
        flat_depth[pix[win]] = zs_a[win].astype(np.float32)
        return Render(rgb, depth)
