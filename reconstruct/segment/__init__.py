"""Seed instance segmentation of the left images.

The paper segments seeds with a trained CenterMask network.  A dataset may ship its own instance masks
(``masks/<id>.png`` + ``scores/<id>.json``, from any network); :func:`frame_instances` uses them when
present and otherwise runs a built-in segmenter (``SegmentConfig.segmenter``):

- ``classical`` (:mod:`~reconstruct.segment.classical`, the default): foreground, seed cores by the
  flash's shading, distance transform and watershed;
- ``learned`` (:mod:`~reconstruct.segment.learned`): a small U-Net trained on the suite's own
  synthetic frames (``panicle train-segmenter``) predicting foreground, seed centres and a distance
  map, decoded to instances by :mod:`~reconstruct.segment.decode` (peaks and watershed).

Both return a :class:`Segmentation` (instance ids and a confidence per instance).
"""

import lazy_loader as _lazy

# Imported on first use, so that importing one module of the package does not import the others (torch).
__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "classical": ["estimate_seed_radius", "instance_scores", "segment_seeds"],
        "config": ["SEGMENTERS", "SegmentConfig", "Segmentation", "scores_at"],
        "decode": ["DecodeConfig", "decode_instances", "instance_targets"],
        "frame": ["frame_instances"],
        "learned": ["SHIPPED_WEIGHTS", "SeedNet", "load_seednet", "segment_learned"],
    },
)
