"""Points observed by several frames (structure-from-motion tracks) in clouds and leave-one-view-out.

References: Python sets of frames per point (the naive form of a track), and each back end's
render of the cloud filtered by those sets.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from metrics.render import get_renderer, has_label, label_words, prepare_cloud
from reconstruct.io.cloud import CloudError, Tracks, read_cloud, tracks_from_pairs, write_ply


def _random_tracks(rng, n: int, n_frames: int) -> list[set[int]]:
    return [
        set(rng.choice(n_frames, size=rng.integers(0, min(5, n_frames + 1)), replace=False).tolist())
        for _ in range(n)
    ]


def _csr(sets: list[set[int]]) -> Tracks:
    point = [k for k, s in enumerate(sets) for _ in s]
    frame = [f for s in sets for f in sorted(s)]
    return tracks_from_pairs(np.array(point, np.int64), np.array(frame, np.int64), len(sets))


@pytest.mark.parametrize("n_frames", [1, 63, 64, 65, 130])
def test_label_words_hold_each_points_set(n_frames):
    rng = np.random.default_rng(n_frames)
    sets = _random_tracks(rng, 300, n_frames)
    tr = _csr(sets)
    words = label_words(tr.offsets, tr.frames, n_frames)
    assert words.dtype == np.int64 and words.shape == (300, -(-n_frames // 64))
    for label in range(n_frames):
        want = np.array([label in s for s in sets])
        np.testing.assert_array_equal(has_label(words, label), want)
        np.testing.assert_array_equal(has_label(torch.from_numpy(words), label).numpy(), want)


def test_tracks_from_pairs_sorts_and_merges_duplicates():
    tr = tracks_from_pairs(np.array([2, 0, 2, 2, 0]), np.array([5, 1, 3, 5, 1]), 4)
    np.testing.assert_array_equal(tr.offsets, [0, 1, 1, 3, 3])
    np.testing.assert_array_equal(tr.frames, [1, 3, 5])
    np.testing.assert_array_equal(tr.first_frame(), [1, -1, 3, -1])
    with pytest.raises(CloudError, match=r"point indices must lie in \[0, 4\)"):
        tracks_from_pairs(np.array([4]), np.array([0]), 4)
    with pytest.raises(CloudError, match="frame indices must be >= 0"):
        tracks_from_pairs(np.array([0]), np.array([-1]), 4)


@pytest.mark.parametrize("fmt", ["binary", "ascii", "npz"])
def test_tracks_round_trip_through_ply_and_npz(tmp_path, fmt):
    rng = np.random.default_rng(3)
    n = 200
    pts, cols = rng.normal(size=(n, 3)), rng.integers(0, 256, (n, 3), dtype=np.uint8)
    sets = _random_tracks(rng, n, 40)
    tr = _csr(sets)
    if fmt == "npz":
        path = tmp_path / "c.npz"
        point, frame = tr.pairs
        np.savez(path, points=pts, colors=cols, track_point=point[::-1], track_frame=frame[::-1])
    else:
        path = write_ply(tmp_path / "c.ply", pts, cols, tracks=tr, ascii=fmt == "ascii")
    c = read_cloud(path)
    assert c.tracks is not None and c.sources is c.tracks
    got = [set(c.tracks.frames[c.tracks.offsets[k] : c.tracks.offsets[k + 1]].tolist()) for k in range(n)]
    assert got == sets
    np.testing.assert_array_equal(c.frame, [min(s) if s else -1 for s in sets])


def test_ply_track_element_with_bad_point_index_refused(tmp_path):
    tr = Tracks(np.array([0, 1]), np.array([0]))
    path = write_ply(tmp_path / "c.ply", np.zeros((1, 3)), np.zeros((1, 3), np.uint8), tracks=tr, ascii=True)
    text = path.read_text().replace("\n0 0\n", "\n7 0\n")
    path.write_text(text)
    with pytest.raises(CloudError, match=r"c.ply: track point indices must lie in \[0, 1\)"):
        read_cloud(path)


@pytest.mark.parametrize("backend", ["numpy", "splat", "surfel"])
def test_leave_one_view_out_drops_every_point_of_the_track(backend):
    """Rendering view v without label v leaves out exactly the points whose track holds v.

    Reference: the one-label-per-point path with label v on those points (and, for the point
    back ends, the render of the filtered cloud; surfels keep the discs sized on the whole cloud).
    """
    rng = np.random.default_rng(11)
    n, n_frames, w, h = 3000, 70, 64, 48
    pts = np.c_[rng.uniform(-0.02, 0.02, n), rng.uniform(-0.015, 0.015, n), rng.uniform(0.09, 0.11, n)]
    cols = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    sets = _random_tracks(rng, n, n_frames)
    for k in range(0, n, 7):
        sets[k] |= {66}  # a label in the second word
    tr = _csr(sets)
    words = label_words(tr.offsets, tr.frames, n_frames)
    K = np.array([[80.0, 0, 31.5], [0, 80.0, 23.5], [0, 0, 1]])
    r = get_renderer(backend)
    cloud = prepare_cloud(pts, cols, words)
    for v in (0, 5, 66):
        keep = np.array([v not in s for s in sets])
        assert 0 < keep.sum() < n
        got = r.render(cloud, None, K, np.eye(4), w, h, exclude_label=v)
        single = prepare_cloud(pts, cols, np.where(keep, n_frames + 1, v))
        want = r.render(single, None, K, np.eye(4), w, h, exclude_label=v)
        np.testing.assert_array_equal(got.rgb, want.rgb)
        np.testing.assert_array_equal(got.depth, want.depth)
        if backend != "surfel":
            filtered = r.render(prepare_cloud(pts[keep], cols[keep]), None, K, np.eye(4), w, h)
            np.testing.assert_array_equal(got.rgb, filtered.rgb)
        full = r.render(cloud, None, K, np.eye(4), w, h)
        assert not np.array_equal(full.depth, got.depth)
