"""Training and evaluating the learned seed segmenter (:mod:`reconstruct.segment.learned`).

- `data`: the training frames and their augmented crops (`load_frames`, `sample_batch`, `Augment`);
- `train`: the resumable, seeded training run behind ``panicle train-segmenter`` (`train_segmenter`,
  `TrainConfig`);
- `evaluate`: instance precision, recall and count error of both segmenters on held-out synthetic
  frames (``python -m bench.segmenter.evaluate``).
"""
