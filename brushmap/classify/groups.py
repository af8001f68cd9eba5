"""Pooling the pixels of one cell: one class posterior per group (``--group COLUMN``).

When a lab maps one cell with many pixels, all of them share the cell's class — and its
parameters θ: the pixels' features are x_ij = f(θ_i) + ε_ij, with independent noise ε but
one θ. So they are *not* independent measurements of different cells, and the product of
their per-pixel likelihood ratios (which treats them so) is far too confident: with the
cervical scene's noise (2 %) small beside the cell-to-cell spread (σ_log = 0.25), 16
pixels of one cell carry barely more information than one.

Rule (Decision, measured in ``benchmarks/bench_spatial.py`` and the tests): the pooled
measurement is the pixels' mean in the classifier's transformed space (log forces and
amplitudes, circular mean of phases) — the estimate of the cell's noiseless features,
with the noise reduced by √k — and the group's index is the per-cell model's probability
at that mean. Because the noise is a small part of the spread, the per-cell model is
nearly the Bayes posterior for the mean too (a hierarchical model with shared θ,
integrated over θ, reduces to it in that limit). The two alternatives are kept for the
comparison: ``product`` (Π_j Λ_j, pixels as independent cells) and ``tempered``
(the geometric mean of the Λ_j, i.e. the product to the power 1/k).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.special import expit

from .model import ClassifierModel
from .prevalence import log_likelihood_ratio

__all__ = ["GROUP_METHODS", "GroupIndex", "group_index"]

GROUP_METHODS = ("mean-features", "product", "tempered")


@dataclass(frozen=True)
class GroupIndex:
    """Per-group pooled index and how many usable pixels each group had."""

    groups: np.ndarray
    index: np.ndarray
    log_lr: np.ndarray
    n_pixels: np.ndarray
    row_group: np.ndarray


def group_index(
    model: ClassifierModel,
    table: pd.DataFrame,
    column: str,
    *,
    usable: np.ndarray,
    cell_log_lr: np.ndarray,
    train_prior: float,
    method: str = "mean-features",
    src: str = "<input>",
) -> GroupIndex:
    """Pool the usable rows of every group of ``table[column]`` (module docstring).

    Parameters
    ----------
    usable
        Rows with evidence (finite channels, in the training domain).
    cell_log_lr
        Per-row log likelihood ratio (used by ``product`` and ``tempered``).
    train_prior
        Class balance of the training cells (divided out of the index).

    Returns
    -------
    GroupIndex
        ``index`` is P(cancer | the group's pixels) at the training prior; NaN for a
        group without a usable pixel (and for its domain check, see ``in_domain``).
    """
    if method not in GROUP_METHODS:
        raise ValueError(f"group method {method!r}; choose from {', '.join(GROUP_METHODS)}")
    if column not in table.columns:
        cols = ", ".join(map(str, table.columns))
        raise ValueError(f"{src}: group {column!r}: not a column (columns: {cols})")
    key = table[column]
    if key.isna().any():
        i = int(np.flatnonzero(key.isna().to_numpy())[0])
        raise ValueError(f"{src}: column {column!r}, row {i}: a missing group")
    groups, row_group = np.unique(key.to_numpy(), return_inverse=True)
    G = groups.size
    use = np.asarray(usable, bool)
    n_pix = np.bincount(row_group[use], minlength=G)
    lr = np.full(G, np.nan)
    if method in ("product", "tempered"):
        s = np.bincount(row_group[use], weights=cell_log_lr[use], minlength=G)
        with np.errstate(invalid="ignore", divide="ignore"):
            lr = s if method == "product" else s / n_pix
    else:
        tr = model.pipeline.named_steps["channels"]
        A = model.channel_matrix(table, src)
        T = np.zeros((G, A.shape[1]))
        if use.any():
            Tu = tr.transform(pd.DataFrame(A[use], columns=list(model.channels)))
            kinds = tr.kinds_
            for j in range(A.shape[1]):
                if kinds[j] == "phase":  # circular mean of the centred phases
                    c = np.bincount(row_group[use], np.cos(Tu[:, j]), G)
                    si = np.bincount(row_group[use], np.sin(Tu[:, j]), G)
                    T[:, j] = np.arctan2(si, c)
                else:
                    with np.errstate(invalid="ignore", divide="ignore"):
                        T[:, j] = np.bincount(row_group[use], Tu[:, j], G) / n_pix
        ok = n_pix > 0
        if ok.any():
            raw = tr.inverse_transform(T[ok])
            p = model.predict_proba(pd.DataFrame(raw, columns=list(model.channels)), src)[:, 1]
            lr[ok] = log_likelihood_ratio(p, train_prior)
    lr[n_pix == 0] = np.nan
    from scipy.special import logit

    index = expit(lr + logit(train_prior))
    return GroupIndex(groups, index, lr, n_pix, row_group)
