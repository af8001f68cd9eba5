"""The brush in a force curve: the steric law in series with a Hertz body and the lever.

MODEL.md §13 (Sokolov et al. 2007; Iyer et al. 2009; the law of Butt et al. 1999). A
sphere of radius R at separation h from the cell body's surface feels, from each brush
of grafting density N and length L,

    F_j(h) = A_j exp(−2π h / L_j)  for h < L_j,  0 beyond,   A_j = 50 k_B T R N_j^{3/2} L_j,

and the brushes add: F_b(h) = Σ_j F_j(h) (one or two; valid for about 0.2 < h/L < 0.9).
The brush, the body and the cantilever carry the same force F: the body indents by the
Hertz law δ(F) = (F/(c E))^{2/3} (c = (4/3)√R/(1 − ν²), :mod:`brushmap.forward.contact`),
and the lever bends by F/k.

Sign convention (Decision)
--------------------------
``H`` is the recorded height of the lever's base (JPK: it *decreases* while the tip
approaches, the convention of :mod:`brushmap.data.afm.afm_curves`), ``H0`` the height at
which the tip would touch the undeformed body with the lever unbent, ``h ≥ 0`` the
brush separation (it decreases as the tip approaches). The tip sits ``F/k`` above the
base's unbent position and the body surface ``δ`` below its undeformed position, so

    H − H0 = h(F) − δ(F) − F/k.                                            (S1)

MODEL.md §13 writes ``Z − Z₀ = h − δ + F/k``; the lever and the body are both in series
with the brush and both *add* travel for a given h, so their terms carry the same sign:
(S1) is that relation with Z the height. (In piezo travel towards the cell,
Z = H0 − H: Z − Z₀ = δ + F/k − h.)

Forward curve
-------------
:func:`steric_force_curve` gives F at every recorded height by inverting (S1), which is
monotone: H(h) = H0 + h − δ(F_b(h)) − F_b(h)/k rises with h (dH/dh ≥ 1) with an upward
jump at each brush edge h = L_j, where F_b drops by A_j e^{−2π}. A safeguarded Newton
iteration in h (a step that leaves the bracket or does not halve the last one is
replaced by a bisection) finds h* = sup{h : H(h) ≤ H_i} for every sample of every curve
at once, to 0.1 pm; for a sample inside an edge's jump, a Newton solve (in δ) of
δ(F) + F/k = H0 + h* − H_i with F on [F_b(h*+), F_b(h*−)] gives the force, which is the
exact answer on the continuous branch and the lever-limited rise across an edge (the
force climbs from F_b(L+) to F_b(L−) while h stays at L). Beyond the longest brush
(H ≥ H0 + L_max) F = 0. Where F exceeds A_1 + A_2 (the brush's force at h = 0) the law
is continued to h < 0 (the exponential, unbounded); :func:`steric_force_curve` returns
the separation so a caller can flag it. Tested against a scipy ``brentq`` solve of (S1)
per sample (tests/forward/test_steric.py).

All functions are pure and broadcast over curves; no Python loop runs per curve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..scene import Contact
from .contact import contact_law

FloatArray = NDArray[np.float64]

__all__ = [
    "BOLTZMANN_J_PER_K",
    "STERIC_PREFACTOR",
    "SphereBody",
    "StericCurve",
    "brush_force_N",
    "hertz_prefactor",
    "steric_amplitude_N",
    "steric_force_N",
    "steric_force_curve",
    "thermal_force_noise_N",
]

#: Boltzmann's constant (exact, SI 2019).
BOLTZMANN_J_PER_K = 1.380649e-23
#: The numerical prefactor of the steric law F = 50 k_B T R N^{3/2} L exp(−2πh/L).
STERIC_PREFACTOR = 50.0
#: Iterations of the safeguarded Newton solves (converged well before).
_MAX_NEWTON = 60
#: Convergence of the separation and of the series balance [m] (0.1 pm).
_TOL_M = 1e-13


def steric_amplitude_N(
    radius_m: ArrayLike, density_per_m2: ArrayLike, length_m: ArrayLike, temperature_K: ArrayLike
):
    """A = 50 k_B T R N^{3/2} L [N]: the steric force at h = 0 (MODEL.md §13)."""
    N = np.maximum(np.asarray(density_per_m2, dtype=float), 0.0)
    return (
        STERIC_PREFACTOR
        * BOLTZMANN_J_PER_K
        * np.asarray(temperature_K, dtype=float)
        * np.asarray(radius_m, dtype=float)
        * N**1.5
        * np.asarray(length_m, dtype=float)
    )


def steric_force_N(
    separation_m: ArrayLike,
    length_m: ArrayLike,
    density_per_m2: ArrayLike,
    radius_m: float,
    temperature_K: float,
    cut: bool = True,
):
    """One brush's steric force on a sphere, F = A exp(−2πh/L) for h < L (MODEL.md §13).

    Parameters
    ----------
    separation_m : array_like
        h, the tip–body separation [m].
    length_m, density_per_m2 : array_like
        L [m] and N [1/m²] (broadcast against ``separation_m``); L = 0 or N = 0: no brush.
    radius_m, temperature_K : float
        R of the sphere and T.
    cut : bool
        Zero for h ≥ L (the law as stated); ``False``: the exponential continued beyond L.
    """
    h = np.asarray(separation_m, dtype=float)
    L = np.asarray(length_m, dtype=float)
    A = steric_amplitude_N(radius_m, density_per_m2, L, temperature_K)
    present = (L > 0) & (A > 0)
    Ls = np.where(present, L, 1.0)
    with np.errstate(over="ignore"):
        f = np.where(present, A * np.exp(np.minimum(-2.0 * math.pi * h / Ls, 700.0)), 0.0)
    if cut:
        f = np.where(h < L, f, 0.0)
    return f


def brush_force_N(separation_m, lengths_m, densities_per_m2, radius_m, temperature_K, cut=True):
    """F_b(h) = Σ_j F_j(h), the brushes' summed force; ``lengths_m``/``densities_per_m2``
    carry the brushes on their last axis (shape ``(..., n_brushes)``), ``separation_m``
    broadcasts against ``(...)``."""
    h = np.asarray(separation_m, dtype=float)[..., None]
    return steric_force_N(
        h,
        np.asarray(lengths_m, float),
        np.asarray(densities_per_m2, float),
        radius_m,
        temperature_K,
        cut,
    ).sum(axis=-1)


def hertz_prefactor(radius_m: float, poisson_ratio: float = 0.5) -> float:
    """c of the sphere's Hertz law F = c E δ^{3/2} (MODEL.md §10, :mod:`.contact`)."""
    return contact_law(
        Contact("sphere", radius_m=float(radius_m), poisson_ratio=poisson_ratio)
    ).prefactor


def thermal_force_noise_N(spring_constant_N_per_m: ArrayLike, temperature_K: float) -> FloatArray:
    """sd of the lever's thermal force noise, √(k_B T k) (equipartition, ½k⟨x²⟩ = ½k_B T)."""
    return np.sqrt(BOLTZMANN_J_PER_K * temperature_K * np.asarray(spring_constant_N_per_m, float))


@dataclass(frozen=True)
class SphereBody:
    """The instrument side of the series balance: sphere radius, Poisson ratio, temperature."""

    radius_m: float
    temperature_K: float = 310.15
    poisson_ratio: float = 0.5

    @property
    def prefactor(self) -> float:
        return hertz_prefactor(self.radius_m, self.poisson_ratio)


@dataclass(frozen=True)
class StericCurve:
    """A simulated steric force curve: force and brush separation at every height.

    Attributes
    ----------
    force_N : ndarray (n_curves, n_samples)
    separation_m : ndarray (n_curves, n_samples)
        h at each sample (``inf`` where no brush touches, negative where F > ΣA_j).
    """

    force_N: FloatArray
    separation_m: FloatArray


def _body_and_lever_m(force, cE, k):
    """δ(F) + F/k, the body's and the lever's share of the travel (S1)."""
    return (np.maximum(force, 0.0) / cE) ** (2.0 / 3.0) + force / k


def steric_force_curve(
    height_m: ArrayLike,
    contact_height_m: ArrayLike,
    youngs_modulus_Pa: ArrayLike,
    lengths_m: ArrayLike,
    densities_per_m2: ArrayLike,
    spring_constant_N_per_m: ArrayLike,
    body: SphereBody,
) -> StericCurve:
    """Force at every recorded height: the series balance (S1) inverted (module docstring).

    Parameters
    ----------
    height_m : array_like (n, m)
        Recorded heights H of each curve (any order).
    contact_height_m : array_like (n,)
        H0, the height of contact with the undeformed body.
    youngs_modulus_Pa : array_like (n,)
        E of the Hertz body.
    lengths_m, densities_per_m2 : array_like (n, n_brushes)
        L_j and N_j of each curve's brushes (0 for an absent brush; order free).
    spring_constant_N_per_m : array_like (n,) or float
        k of the lever.
    body : SphereBody
        Radius, temperature, Poisson ratio.

    Returns
    -------
    StericCurve
        F ≥ 0 and h at every sample.

    Raises
    ------
    ValueError
        Non-finite inputs, a non-positive modulus or spring constant, negative lengths
        or densities.
    """
    H = np.atleast_2d(np.asarray(height_m, dtype=float))
    n = H.shape[0]
    H0 = np.broadcast_to(np.asarray(contact_height_m, float), (n,))[:, None]
    E = np.broadcast_to(np.asarray(youngs_modulus_Pa, float), (n,))[:, None]
    k = np.broadcast_to(np.asarray(spring_constant_N_per_m, float), (n,))[:, None]
    L = np.atleast_2d(np.asarray(lengths_m, float))
    N = np.atleast_2d(np.asarray(densities_per_m2, float))
    L = np.broadcast_to(L, (n, L.shape[-1]))[:, None, :]
    N = np.broadcast_to(N, (n, N.shape[-1]))[:, None, :]
    for name, v in (
        ("height_m", H),
        ("contact_height_m", H0),
        ("youngs_modulus_Pa", E),
        ("spring_constant_N_per_m", k),
        ("lengths_m", L),
        ("densities_per_m2", N),
    ):
        if not np.all(np.isfinite(v)):
            raise ValueError(f"steric_force_curve: {name} must be finite")
    if np.any(E <= 0) or np.any(k <= 0):
        raise ValueError(
            "steric_force_curve: youngs_modulus_Pa and spring_constant_N_per_m must be > 0"
        )
    if np.any(L < 0) or np.any(N < 0):
        raise ValueError("steric_force_curve: brush lengths and densities must be >= 0")
    R, T = body.radius_m, body.temperature_K
    cE = body.prefactor * E
    present = (N > 0) & (L > 0)
    Ls = np.where(present, L, 1.0)
    lnA = np.where(present, np.log(np.maximum(steric_amplitude_N(R, N, Ls, T), 1e-300)), -np.inf)
    a = 2.0 * math.pi / Ls  # (n, 1, b)
    Lcut = np.where(present, L, -np.inf)
    Lmax = np.max(np.where(present, L, 0.0), axis=-1)  # (n, 1)

    def parts(h):
        hb = h[..., None]
        with np.errstate(over="ignore"):
            f = np.where(hb < Lcut, np.exp(np.minimum(lnA - a * hb, 700.0)), 0.0)
        return f.sum(axis=-1), (a * f).sum(axis=-1)

    def G(h):
        F, aF = parts(h)
        d = (np.maximum(F, 0.0) / cE) ** (2.0 / 3.0)
        g = H0 + h - d - F / k - H
        with np.errstate(divide="ignore", invalid="ignore"):
            dd = np.where(F > 0, 2.0 * d / (3.0 * F), 0.0)
        return g, 1.0 + (dd + 1.0 / k) * aF

    free = H >= H0 + Lmax
    # no brush: the tip meets the body itself, h = 0 (a hard wall; the force from the
    # body and the lever alone, below)
    bare = np.broadcast_to(Lmax <= 0, H.shape) & ~free
    hi = np.broadcast_to(Lmax, H.shape).copy()
    lo = np.zeros_like(H)
    # the continuation below h = 0 (F > ΣA): widen the bracket until H(lo) ≤ H
    span = np.maximum(Lmax, 1e-9)
    for _ in range(60):
        bad = (G(lo)[0] > 0) & ~free & ~bare
        if not bad.any():
            break
        lo = np.where(bad, lo - np.broadcast_to(span, H.shape), lo)
        span = span * 2.0
    # safeguarded Newton on G(h) = H(h) − H (dG/dh ≥ 1): a step that leaves the bracket,
    # or fails to halve it, is replaced by a bisection
    tol = _TOL_M
    h = 0.5 * (lo + hi)
    last = hi - lo
    for _ in range(_MAX_NEWTON):
        g, dg = G(h)
        below = g <= 0
        lo = np.where(below, h, lo)
        hi = np.where(below, hi, h)
        step = g / dg
        new = h - step
        ok = (new > lo) & (new < hi) & (np.abs(step) <= 0.5 * last)
        h_next = np.where(ok, new, 0.5 * (lo + hi))
        last = np.abs(h_next - h)
        h = h_next
        if np.all((hi - lo <= tol) | (np.abs(g) <= tol) | free | bare):
            break
    h_star = np.where(np.abs(G(h)[0]) <= np.abs(G(lo)[0]), h, lo)
    # a sample inside an edge's jump (G changes sign across a drop of F_b): the force
    # solves δ(F) + F/k = H0 + h* − H on [F_b(h*+), F_b(h*−)]; in the indentation,
    # q(δ) = δ + c E δ^{3/2}/k − t is convex and increasing, so Newton from δ = t
    # (where q ≥ 0) converges monotonically
    f_left, f_right = parts(lo)[0], parts(hi)[0]
    h_star = np.where(bare, 0.0, h_star)
    f_left = np.where(bare, np.inf, f_left)
    gap = ((np.abs(G(h_star)[0]) > 10.0 * tol) & ~free) | bare
    F = parts(h_star)[0]
    if gap.any():
        # inside a jump h is the edge itself: snap to the nearest brush edge
        Lb = np.broadcast_to(np.where(present, L, np.inf), (*H.shape, L.shape[-1]))
        j = np.argmin(np.abs(Lb - h_star[..., None]), axis=-1)
        edge = np.take_along_axis(Lb, j[..., None], axis=-1)[..., 0]
        h_star = np.where(gap & np.isfinite(edge) & ~bare, edge, h_star)
        t = np.maximum((H0 + h_star - H)[gap], 0.0)
        ratio = (np.broadcast_to(cE, H.shape) / np.broadcast_to(k, H.shape))[gap]
        d = t.copy()
        for _ in range(_MAX_NEWTON):
            q = d + ratio * d**1.5 - t
            d_new = np.maximum(d - q / (1.0 + 1.5 * ratio * np.sqrt(d)), 0.0)
            if np.all(np.abs(d_new - d) <= 1e-3 * tol):
                d = d_new
                break
            d = d_new
        Fg = np.broadcast_to(cE, H.shape)[gap] * d**1.5
        F[gap] = np.clip(Fg, f_right[gap], f_left[gap])
    F = np.where(free, 0.0, F)
    h_out = np.where(free, np.inf, h_star)
    return StericCurve(F, h_out)
