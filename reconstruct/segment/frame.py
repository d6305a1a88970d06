"""Seed instances of a frame: the dataset's own masks where it has them, else a built-in segmenter."""

from __future__ import annotations

import numpy as np

from reconstruct.check import DatasetError
from reconstruct.io import Panicle
from reconstruct.segment.classical import segment_seeds
from reconstruct.segment.config import Segmentation, SegmentConfig


def frame_instances(panicle: Panicle, frame_id: str, config: SegmentConfig | None = None) -> Segmentation:
    """Seed instances of one frame's left image.

    Uses the dataset's ``masks/<frame_id>.png`` and ``scores/<frame_id>.json``
    (every instance 1.0 without a scores file) when the mask exists and
    ``config.use_dataset_masks``; otherwise runs :func:`segment_seeds` on the left image.

    panicle : the panicle whose frame it is.
    Returns a :class:`Segmentation` (mask (h, w) int32, scores id -> [0, 1]).
    Dataset ids are kept as they are (not renumbered); a dataset mask whose ids do not fit int32, or
    whose scores file lacks one of them, raises :class:`~reconstruct.check.DatasetError` naming the file.
    """
    config = config or SegmentConfig()
    if config.use_dataset_masks and panicle.mask_path(frame_id).is_file():
        mask = panicle.load_mask(frame_id)
        if mask.size and mask.max() > np.iinfo(np.int32).max:
            raise DatasetError(
                f"{panicle.mask_path(frame_id)}: instance id {int(mask.max())} does not fit int32"
            )
        scores = panicle.load_scores(frame_id)
        ids = np.unique(mask[mask != 0])  # the seeds' few per cent of the pixels, not the whole image
        missing = [int(i) for i in ids if int(i) not in scores]
        if missing:
            raise DatasetError(
                f"{panicle.scores_path(frame_id)}: no confidence for instance {missing[0]} "
                f"of {panicle.mask_path(frame_id)}"
                + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else "")
            )
        present = {int(i) for i in ids}
        return Segmentation(mask.astype(np.int32), {k: float(v) for k, v in scores.items() if k in present})
    if config.segmenter == "learned":
        from reconstruct.segment.learned import segment_learned  # torch: imported only when asked for

        return segment_learned(panicle.load_left(frame_id), config)
    return segment_seeds(panicle.load_left(frame_id), config)
