"""Feature transforms of the classifier: channel selection, logs, centred phases.

Which transform each channel gets follows from its unit suffix (MODEL.md §1):

* magnitudes (``*_N``, ``*_m``: forces and amplitudes) →
  ``asinh(x / (2 s))``, with ``s`` the channel's absolute noise floor. For
  x ≫ s this is ``log(x / s)`` up to a constant, so the multiplicative
  cell-to-cell variability (log-normal parameters, MODEL.md §7) and the relative
  noise become additive and roughly Gaussian, which keeps the log likelihood
  ratio close to quadratic; for |x| ≲ s (a channel buried in its noise floor,
  such as the LF amplitude of the default scene, whose noisy values can be
  negative) it is linear and finite.
* phases (``*_rad``) → ``wrap(φ − φ̄)`` in (−π, π], with φ̄ the circular mean of
  the training cells, so a phase cluster near ±π is not cut in two.
* anything else (``*_Hz``, ``*_per_s``, …) → unchanged.

:class:`ChannelTransform` is a scikit-learn transformer that takes a DataFrame
(or an array whose columns are in ``channels`` order) and returns a float array.
It follows scikit-learn's estimator conventions (``validate_data``,
``n_features_in_``/``feature_names_in_``, ``get_feature_names_out``; tested with
``sklearn.utils.estimator_checks``): with ``channels=None`` it takes the input's
columns as they come (names from a DataFrame, else ``x0, x1, …``, which have no
unit suffix and so pass unchanged).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.utils.validation import check_is_fitted, validate_data

__all__ = ["ChannelTransform", "channel_kind"]


def channel_kind(name: str) -> str:
    """``"magnitude"``, ``"phase"`` or ``"linear"`` from the unit suffix of ``name``."""
    if name.endswith("_N") or name.endswith("_m"):
        return "magnitude"
    if name.endswith("_rad"):
        return "phase"
    return "linear"


def _wrap(phi: np.ndarray) -> np.ndarray:
    return np.pi - np.mod(np.pi - phi, 2 * np.pi)


class ChannelTransform(TransformerMixin, BaseEstimator):
    """Select the model's channels and apply the per-channel transform.

    Parameters
    ----------
    channels : tuple of str or None
        Feature names, in order. A DataFrame input must have these columns (others
        are ignored); an array input must have them as its columns in this order.
        ``None``: every input column, named by the DataFrame (or ``x0, x1, …``).
    floors : tuple of float or None
        Absolute noise floor of each channel (the scale of ``asinh``), same
        order. ``None`` or a zero floor uses 1e-3 × the median |x| of the
        training cells.

    Attributes
    ----------
    names_ : list of str
        Channel names used (``channels``, or the input's).
    kinds_ : list of str
        Transform per channel (:func:`channel_kind`).
    scales_ : ndarray
        Scale s of each magnitude channel (1 for the others).
    centres_ : ndarray
        Circular mean of each phase channel (0 for the others).
    n_features_in_ : int
    feature_names_in_ : ndarray of str
        Present when fitted on a DataFrame.
    """

    def __init__(self, channels: tuple[str, ...] | None = None, floors: tuple | None = None):
        self.channels = channels
        self.floors = floors

    def _select(self, X):
        if self.channels and isinstance(X, pd.DataFrame):
            chans = list(self.channels)
            missing = [c for c in chans if c not in X.columns]
            if missing:
                raise ValueError(f"input lacks channel column(s) {', '.join(missing)}")
            return X[chans]
        return X

    def fit(self, X, y=None) -> ChannelTransform:
        """Learn the magnitude scales (when no floor is given) and the phase centres."""
        if self.channels is not None and len(self.channels) == 0:
            raise ValueError("ChannelTransform needs at least one channel (or channels=None)")
        A = validate_data(self, self._select(X), reset=True, dtype=np.float64)
        if self.channels:
            if A.shape[1] != len(self.channels):
                raise ValueError(
                    f"expected {len(self.channels)} columns ({', '.join(self.channels)}), "
                    f"got {A.shape[1]}"
                )
            self.names_ = list(self.channels)
        elif hasattr(self, "feature_names_in_"):
            self.names_ = [str(c) for c in self.feature_names_in_]
        else:
            self.names_ = [f"x{j}" for j in range(A.shape[1])]
        d = len(self.names_)
        floors = self.floors if self.floors is not None else (None,) * d
        if len(floors) != d:
            raise ValueError(f"{len(floors)} floors for {d} channels")
        self.kinds_ = [channel_kind(c) for c in self.names_]
        self.scales_ = np.ones(d)
        self.centres_ = np.zeros(d)
        for j, (kind, fl) in enumerate(zip(self.kinds_, floors, strict=True)):
            col = A[:, j]
            if kind == "magnitude":
                if fl is not None and fl > 0:
                    self.scales_[j] = 2.0 * float(fl)
                else:
                    med = float(np.median(np.abs(col)))
                    self.scales_[j] = 1e-3 * med if med > 0 else 1.0
            elif kind == "phase":
                self.centres_[j] = float(np.angle(np.mean(np.exp(1j * col))))
        return self

    def transform(self, X) -> np.ndarray:
        """Transformed channels as a float array (n_cells, n_channels)."""
        check_is_fitted(self, "scales_")
        A = validate_data(self, self._select(X), reset=False, dtype=np.float64, copy=True)
        for j, kind in enumerate(self.kinds_):
            if kind == "magnitude":
                A[:, j] = np.arcsinh(A[:, j] / self.scales_[j])
            elif kind == "phase":
                A[:, j] = _wrap(A[:, j] - self.centres_[j])
        return A

    def inverse_transform(self, X) -> np.ndarray:
        """Channels in their own units from transformed values (phases wrapped)."""
        check_is_fitted(self, "scales_")
        A = np.array(X, dtype=np.float64, copy=True)
        for j, kind in enumerate(self.kinds_):
            if kind == "magnitude":
                A[:, j] = np.sinh(A[:, j]) * self.scales_[j]
            elif kind == "phase":
                A[:, j] = _wrap(A[:, j] + self.centres_[j])
        return A

    def get_feature_names_out(self, input_features=None) -> np.ndarray:
        check_is_fitted(self, "scales_")
        prefix = {"magnitude": "asinh", "phase": "dphase", "linear": "id"}
        return np.array(
            [f"{prefix[k]}({c})" for c, k in zip(self.names_, self.kinds_, strict=True)],
            dtype=object,
        )
