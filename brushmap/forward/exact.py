"""Exact-LTI route: DQM + matrix exponential with forcing generators (MODEL.md §5.2).

Between stage switches the force-clamp system (:mod:`brushmap.forward.system`)
is ẋ = Mx with the forcing generators (A sin, A cos, z, v, 1) in the state, so
one sample is x ← e^{Mh}x, exact at the sample times with no step-size error.
Vectorised over cells; stage switches are located by bracketed Newton on
σ(τ) = e_σᵀ e^{Mτ} x to machine precision.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from ..scene import Cantilever
from .cell import CellLaw, CellParams
from .system import Drive, Signals, solve_piecewise

FloatArray = NDArray[np.float64]

__all__ = ["exact_lti", "expm_propagator"]


def _expm(A: FloatArray) -> FloatArray:
    return scipy.linalg.expm(A)


class _ExpmPropagator:
    """Exact propagator x(t₀ + τ) = e^{Mτ} x(t₀) of one stage (exact-LTI route)."""

    def __init__(self, M: FloatArray):
        self.M = M

    def __call__(self, tau: float) -> FloatArray:
        return _expm(self.M * tau)


def _one_sample(M: FloatArray, h: float) -> FloatArray:
    return _expm(M * h)


def expm_propagator(M: FloatArray) -> _ExpmPropagator:
    """P(τ) = e^{Mτ} of one stage matrix ``M``."""
    return _ExpmPropagator(M)


def exact_lti(
    cell: CellParams,
    cantilever: Cantilever,
    drive: Drive,
    *,
    dqm_points: int = 9,
    dynamic: bool = True,
    quasistatic: bool = True,
    max_switches: int = 1_000_000,
    law: CellLaw | None = None,
) -> Signals:
    """Exact-LTI route: DQM + matrix exponential with forcing generators (MODEL.md §5.2).

    Parameters
    ----------
    cell
        Cells to simulate (vectorised).
    cantilever, drive
        Instrument and one protocol run.
    dqm_points
        N of Eq. 21.
    dynamic, quasistatic
        Which of the two runs to compute (the other's arrays are NaN-free zeros).
    max_switches
        Bound on the stage switches of one run (a :class:`RouteError` beyond it).
    law
        The scene's :class:`~brushmap.forward.cell.CellLaw` (series strain, tensile
        ε_c; default: printed Eq. 6, symmetric law).

    Returns
    -------
    Signals
        Exact at the sample times (up to rounding); stage switches located to
        machine precision.
    """
    return solve_piecewise(
        cell,
        cantilever,
        drive,
        dqm_points=dqm_points,
        dynamic=dynamic,
        quasistatic=quasistatic,
        max_switches=max_switches,
        route="exact",
        one_sample=_one_sample,
        stage_propagator=expm_propagator,
        law=law,
    )
