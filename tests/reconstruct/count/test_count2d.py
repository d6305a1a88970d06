"""2D count baseline: view selection in closed form, border test, counts against GT masks."""

from __future__ import annotations

import numpy as np

from reconstruct.camera import look_at
from reconstruct.count import Count2DConfig, count2d, fully_inside, image_count, views_90


def test_views_90_on_a_double_ring():
    poses = []
    for ring, z in enumerate((-0.02, 0.02)):
        for k in range(12):
            a = 2 * np.pi * (k + 0.5 * ring) / 12
            poses.append(look_at([0.2 * np.cos(a), 0.2 * np.sin(a), z], [0, 0, 0]))
    idx = views_90(np.stack(poses))
    assert idx == [0, 3, 6, 9]  # frame 0's ring, exactly 90 degrees apart


def test_fully_inside_and_counts():
    m = np.zeros((20, 30), int)
    m[5:8, 5:8] = 1
    m[10:12, 10:14] = 2
    assert fully_inside(m, 2)
    m2 = m.copy()
    m2[0, 15] = 3
    assert not fully_inside(m2, 2)
    assert image_count(m, {1: 0.9, 2: 0.3}, Count2DConfig(min_confidence=0.5)) == 1


def test_count2d_on_tiny(tiny_panicle):
    out = count2d(tiny_panicle)
    gt = {
        fid: len(set(np.unique(tiny_panicle.load_mask(fid)).tolist()) - {0}) for fid in tiny_panicle.frame_ids
    }
    assert out["per_image"] == gt  # dataset masks, every score 1.0
    assert len(out["views_90"]) == 4 and len(set(out["views_90"])) == 4
    az = np.array(out["azimuth_deg"]) % 360
    assert np.all(np.abs(((az - [0, 90, 180, 270]) + 180) % 360 - 180) <= 45.0 / 2 + 1e-6)
