"""Object masks (`object/<id>.png`) keep the background out of the per-frame clouds."""

from __future__ import annotations

import shutil

import cv2
import numpy as np

from reconstruct.config import PipelineConfig
from reconstruct.frames import frame_clouds, frames_key
from reconstruct.io import load_panicle


def test_stereo_frame_clouds_keep_only_object_pixels(tiny_dataset, tmp_path):
    src = tmp_path / "data" / "p000"
    shutil.copytree(tiny_dataset / "p000", src)
    p0 = load_panicle(src)
    (src / "object").mkdir()
    for fid in p0.frame_ids:  # the left half of every image is "the object"
        m = np.zeros((p0.calib.height, p0.calib.width), np.uint8)
        m[:, : p0.calib.width // 2] = 255
        cv2.imwrite(str(src / "object" / f"{fid}.png"), m)
    p = load_panicle(src)
    cfg = PipelineConfig()
    (without,) = frame_clouds(p0, cfg, only={0})
    (fc,) = frame_clouds(p, cfg, cache_dir=tmp_path / "cache", only={0})
    left = without.pixels[:, 1] < p.calib.width // 2
    assert 0 < left.sum() < len(without)  # the cut removes something and keeps something
    assert (fc.pixels[:, 1] < p.calib.width // 2).all()
    np.testing.assert_array_equal(fc.pixels, without.pixels[left])
    np.testing.assert_array_equal(fc.instance, without.instance[left])
    # a cache made with object masks is not the one made without
    assert frames_key(cfg, objects=True) != frames_key(cfg)
    assert (tmp_path / "cache" / frames_key(cfg, objects=True)).is_dir()
