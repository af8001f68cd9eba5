"""Classify: the mapping index (calibrated P(cancer | features)) and channel importance.

* :mod:`~brushmap.classify.model` — training, model selection, safe (skops) saving;
* :mod:`~brushmap.classify.mapping` — the index on tables and (y, x) maps, PNGs;
* :mod:`~brushmap.classify.importance` — channel ablation and permutation importance;
* :mod:`~brushmap.classify.metrics` — ROC AUC, Brier score, expected calibration error;
* :mod:`~brushmap.classify.transforms` — per-channel feature transforms.

Submodules are imported on use, so importing this package does not load scikit-learn.
"""
