"""Classify: the mapping index (calibrated P(cancer | features)) and channel importance.

* :mod:`~brushmap.classify.model` — training, model selection, safe (skops) saving;
* :mod:`~brushmap.classify.train` — ``brushmap train`` as a function (scene → model file);
* :mod:`~brushmap.classify.domain` — the training domain stored with a model, refusals;
* :mod:`~brushmap.classify.mapping` — the index on tables and (y, x) maps, PNGs, and the
  map-level options (``--spatial``, ``--prevalence``, ``--group``);
* :mod:`~brushmap.classify.spatial` — the latent class field with a learned spatial prior;
* :mod:`~brushmap.classify.prevalence` — shifting the index to a map's class prior, EM;
* :mod:`~brushmap.classify.groups` — one posterior for all pixels of one cell;
* :mod:`~brushmap.classify.importance` — channel ablation and permutation importance;
* :mod:`~brushmap.classify.metrics` — ROC AUC, Brier score, expected calibration error;
* :mod:`~brushmap.classify.transforms` — per-channel feature transforms.

Submodules are imported on use, so importing this package does not load scikit-learn.
"""
