"""The learned segmenter: its decoder against known instances, a network that overfits one frame, and
weights files that are not what they claim."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from reconstruct.check import InputError
from reconstruct.evaluate import instance_precision_recall
from reconstruct.segment.decode import DecodeConfig, decode_instances, instance_targets
from reconstruct.segment.learned import SeedNet, load_seednet, normalise_photo, predict_maps, save_seednet


def _discs(h: int, w: int, step: int, radius: tuple[float, float], seed: int, gap: bool = True) -> np.ndarray:
    """An instance mask of discs on a grid (jittered radii); ``gap`` keeps a pixel between neighbours."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:h, :w]
    lab = np.zeros((h, w), np.int32)
    k = 1
    for cy in range(step // 2, h - step // 2 + 1, step):
        for cx in range(step // 2, w - step // 2 + 1, step):
            r = rng.uniform(*radius)
            m = ((yy - cy) ** 2 + (xx - cx) ** 2 <= r * r) & (lab == 0)
            if gap:
                m &= ~np.isin(
                    np.pad(lab, 1)[:-2, 1:-1] + np.pad(lab, 1)[2:, 1:-1] + np.pad(lab, 1)[1:-1, :-2]
                    + np.pad(lab, 1)[1:-1, 2:], [0], invert=True,
                )  # fmt: skip
            lab[m] = k
            k += 1
    return lab


def _same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two instance masks are the same up to the ids' names."""
    pairs = set(zip(a.ravel().tolist(), b.ravel().tolist()))
    fwd, back = {}, {}
    for x, y in pairs:
        if (x == 0) != (y == 0) or fwd.setdefault(x, y) != y or back.setdefault(y, x) != x:
            return False
    return True


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_decoder_recovers_separate_instances_exactly(seed):
    lab = _discs(90, 120, 18, (4.0, 7.5), seed)
    t = instance_targets(lab)
    assert t.shape == (3, 90, 120) and t.dtype == np.float32
    assert np.array_equal(t[0] > 0, lab > 0) and t[1].max() == 1.0 and np.isclose(t[2].max(), 1.0)
    seg = decode_instances(t[0], t[1], t[2])
    assert _same_partition(seg.mask, lab)
    assert sorted(seg.scores) == list(range(1, lab.max() + 1)) and all(s == 1.0 for s in seg.scores.values())


def test_touching_instances_are_split_where_they_meet():
    """Discs packed so that neighbours touch (no gap): each is recovered at IoU >= 0.9."""
    lab = _discs(90, 120, 11, (5.5, 6.5), 3, gap=False)
    t = instance_targets(lab)
    seg = decode_instances(t[0], t[1], t[2])
    pr = instance_precision_recall(seg.mask, lab, iou=0.9)
    assert pr.precision == 1.0 and pr.recall == 1.0, pr


def test_an_empty_or_flat_map_gives_no_instance():
    z = np.zeros((20, 30))
    assert decode_instances(z, z, z).mask.max() == 0
    assert decode_instances(np.ones((20, 30)), z, z).scores == {}  # foreground but no centre above threshold
    with pytest.raises(InputError, match="one shape"):
        decode_instances(z, z, np.zeros((20, 31)))
    with pytest.raises(InputError):
        DecodeConfig(fg_threshold=1.5)


def _seed_image(lab: np.ndarray, seed: int) -> np.ndarray:
    """Brown domes on a black background, brightest at each instance's centre (like a flash photo)."""
    rng = np.random.default_rng(seed)
    t = instance_targets(lab)
    dome = np.sqrt(np.clip(t[2], 0, 1))
    base = np.array([170, 110, 60], float)
    img = (t[0] > 0)[..., None] * (0.35 + 0.65 * dome[..., None]) * base
    return np.clip(img + rng.normal(0, 4, img.shape), 0, 255).astype(np.uint8)


def test_a_network_trained_on_one_frame_learns_it():
    """A few hundred steps on one 64 x 96 frame: the loss falls and the decoded recall passes 0.9."""
    from bench.segmenter.train import loss_terms

    torch.manual_seed(0)
    torch.set_num_threads(1)
    lab = _discs(64, 96, 13, (4.5, 6.0), 0, gap=False)
    img = _seed_image(lab, 0)
    x = torch.from_numpy(normalise_photo(img))[None]
    y = torch.from_numpy(instance_targets(lab))[None]
    model = SeedNet(8)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(300):
        terms = loss_terms(model(x), y, 20.0)
        loss = sum(terms.values())
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10])
    model.eval()
    maps = predict_maps(model, img)
    pr = instance_precision_recall(decode_instances(*maps).mask, lab)
    assert pr.recall > 0.9 and pr.precision > 0.9, pr


def test_bad_weights_files_are_one_line_naming_the_file(tmp_path):
    missing = tmp_path / "none.pt"
    with pytest.raises(InputError, match="no such weights file"):
        load_seednet(missing)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x89PNG not a torch file")
    with pytest.raises(InputError) as e:
        load_seednet(junk)
    assert str(junk) in str(e.value) and "\n" not in str(e.value)
    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {}}, foreign)
    with pytest.raises(InputError, match="not a seed-segmenter weights file"):
        load_seednet(foreign)
    wrong = tmp_path / "wrong.pt"
    save_seednet(SeedNet(8), wrong)
    blob = torch.load(wrong, weights_only=True)
    blob["width"] = 12  # the tensors are those of width 8
    torch.save(blob, wrong)
    with pytest.raises(InputError, match=r"weights do not fit SeedNet\(width=12\)") as e:
        load_seednet(wrong)
    assert "\n" not in str(e.value)
    ok = tmp_path / "ok.pt"
    save_seednet(SeedNet(4), ok)
    assert load_seednet(ok).width == 4


def test_the_shipped_weights_find_the_seeds_of_a_held_out_frame(tiny_dataset):
    """The tiny tier of seed 0 was not trained on (docs/notes/segment.md): the shipped network finds
    most of its full seeds, through frame_instances as the pipeline asks for them."""
    from reconstruct.io import load_panicle
    from reconstruct.segment import SegmentConfig, frame_instances

    p = load_panicle(tiny_dataset / "p001")
    fid = p.frame_ids[5]
    seg = frame_instances(p, fid, SegmentConfig(use_dataset_masks=False, segmenter="learned"))
    pr = instance_precision_recall(seg.mask, p.load_mask(fid), min_gt_area=33)
    assert pr.recall > 0.85 and pr.precision > 0.8, pr
    assert set(seg.scores) == set(range(1, seg.mask.max() + 1))
    assert all(0 <= v <= 1 for v in seg.scores.values())


def test_a_retrained_weights_file_is_another_frame_cache(tmp_path):
    """The frame cache's key follows the weights file's contents, not only its name."""
    from reconstruct.config import PipelineConfig
    from reconstruct.frames import frames_key
    from reconstruct.segment import SegmentConfig

    m = tmp_path / "m.pt"

    def key() -> str:
        return frames_key(PipelineConfig(segment=SegmentConfig(segmenter="learned", model=str(m))))

    save_seednet(SeedNet(4), m)
    first = key()
    assert key() == first
    torch.manual_seed(1)
    save_seednet(SeedNet(4), m)  # retrained in place: same path, other weights
    assert key() != first
    assert frames_key(PipelineConfig()) != first
