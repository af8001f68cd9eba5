"""Cantilever: beam properties and its differential-quadrature discretisation.

The cantilever is an Euler–Bernoulli beam (Eq. 13),

    m ẅ + γ ẇ + EI w'''' = 0,   0 < x < l,

clamped and dithered at x = 0 (w = A sin ωt, w' = 0) and loaded at the tip by the
cell (w'' = 0, EI w''' = −S σ; Eq. 14 and the tip-condition Decision of
MODEL.md §4). Space is discretised with the differential quadrature method
(DQM, Eqs. 19–21) on the Gauss–Chebyshev–Lobatto grid of Eq. 21.

Formulation (chosen for conditioning)
-------------------------------------
* The grid and weights are built on the unit interval ξ = x/l and scaled by
  powers of 1/l only where physical units are needed, so N = 41 does not
  multiply l⁻⁴ ≈ 6e14 into the weights.
* Grid points use ξᵢ = sin²((i−1)π/(2(N−1))), equal to Eq. 21 but without the
  cancellation of 1 − cos near ξ = 0.
* The first-order weights are the Lagrange-interpolation weights of Eq. 19
  (Shu's explicit formula); the higher orders use Shu's recurrence, which equals
  the matrix products of Eq. 20 in exact arithmetic, with every diagonal set by
  the negative-sum rule (each row of a derivative matrix annihilates constants).
  This keeps the low natural frequencies accurate to ~1e-10 at N = 41.
* Boundary conditions replace the equations at the two points next to each end
  (the classical DQM δ-free treatment): the four values w₁, w₂, w_{N−1}, w_N are
  eliminated with the four boundary conditions, leaving N − 4 interior degrees
  of freedom.

Condensed system
----------------
With interior values wᵢ (i = 3 … N−2), base displacement w₀ and tip load P = Sσ,

    m ẅᵢ + γ ẇᵢ + (EI/l⁴)(K wᵢ + g₀ w₀) − (g_P/l) P = 0,
    w_tip = a·wᵢ + c w₀ + b P.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from ..scene import Cantilever

FloatArray = NDArray[np.float64]

__all__ = [
    "BeamProperties",
    "DQMBeam",
    "StableBeam",
    "beam_properties",
    "clamped_free_roots",
    "dqm_beam",
    "dqm_beam_stable",
    "dqm_grid",
    "dqm_weights",
    "natural_frequencies",
]

#: First roots βl of the clamped–free frequency equation 1 + cos βl cosh βl = 0.
CLAMPED_FREE_ROOTS = (
    1.8751040687119611,
    4.6940911329741745,
    7.8547574382376126,
    10.995540734875467,
    14.137168391046471,
)


def clamped_free_roots(k: int) -> FloatArray:
    """First ``k`` roots of 1 + cos(βl)cosh(βl) = 0, solved by Newton from the
    asymptote (2j − 1)π/2 (an independent check of the DQM frequencies)."""
    out = []
    for j in range(1, k + 1):
        x = (2 * j - 1) * np.pi / 2 + (0.3 if j == 1 else 0.0)
        for _ in range(60):
            # f = cos x + 1/cosh x (divide by cosh for conditioning)
            f = np.cos(x) + 1.0 / np.cosh(x)
            df = -np.sin(x) - np.tanh(x) / np.cosh(x)
            dx = f / df
            x -= dx
            if abs(dx) < 1e-15 * x:
                break
        out.append(x)
    return np.array(out)


@dataclass(frozen=True)
class BeamProperties:
    """Derived properties of the cantilever (MODEL.md §2)."""

    length_m: float
    EI_N_m2: float
    mass_per_length_kg_per_m: float
    contact_area_m2: float
    damping_N_s_per_m2: float
    spring_constant_N_per_m: float
    f1_Hz: float
    quality_factor: float

    @property
    def omega1_rad_per_s(self) -> float:
        return 2 * np.pi * self.f1_Hz

    @property
    def ringdown_s(self) -> float:
        """Amplitude decay time of the first mode, τ = 2m/γ (= 2Q/ω₁; ∞ for γ = 0)."""
        if self.damping_N_s_per_m2 <= 0:
            return float("inf")
        return 2 * self.mass_per_length_kg_per_m / self.damping_N_s_per_m2


def beam_properties(c: Cantilever) -> BeamProperties:
    """I = bh³/12, m = ρbh, k_c = 3EI/l³, f₁ = (1.8751²/2π)√(EI/(m l⁴)), γ = mω₁/Q."""
    I = c.width_m * c.thickness_m**3 / 12
    EI = c.youngs_modulus_Pa * I
    m = c.density_kg_per_m3 * c.width_m * c.thickness_m
    l = c.length_m
    w1 = CLAMPED_FREE_ROOTS[0] ** 2 * np.sqrt(EI / (m * l**4))
    if c.damping_N_s_per_m2 is not None:
        gamma = c.damping_N_s_per_m2
        Q = m * w1 / gamma if gamma > 0 else np.inf
    else:
        gamma = m * w1 / c.quality_factor
        Q = c.quality_factor
    return BeamProperties(
        length_m=l,
        EI_N_m2=EI,
        mass_per_length_kg_per_m=m,
        contact_area_m2=c.contact_area_m2,
        damping_N_s_per_m2=gamma,
        spring_constant_N_per_m=3 * EI / l**3,
        f1_Hz=w1 / (2 * np.pi),
        quality_factor=Q,
    )


def dqm_grid(n_points: int) -> FloatArray:
    """Gauss–Chebyshev–Lobatto points on [0, 1] (Eq. 21 divided by l)."""
    if n_points < 5:
        raise ValueError(f"dqm_points = {n_points}: the clamped–free beam needs at least 5")
    i = np.arange(n_points)
    return np.sin(i * np.pi / (2 * (n_points - 1))) ** 2


def dqm_weights(xi: FloatArray, max_order: int = 4) -> list[FloatArray]:
    """DQM weight matrices of orders 1 … ``max_order`` on the grid ``xi``.

    Order 1 (Eq. 19): A_ij = M(xᵢ)/((xᵢ − xⱼ) M(xⱼ)), M(xᵢ) = Πₖ≠ᵢ(xᵢ − xₖ).
    Order r > 1 (Shu's recurrence; equal to the products of Eq. 20):
    W⁽ʳ⁾_ij = r (A_ij W⁽ʳ⁻¹⁾_ii − W⁽ʳ⁻¹⁾_ij/(xᵢ − xⱼ)), i ≠ j, diagonals by the
    negative-sum rule.
    """
    x = np.asarray(xi, dtype=np.float64)
    dx = x[:, None] - x[None, :]
    np.fill_diagonal(dx, 1.0)
    # M(x_i) as a product, in log-magnitude/sign form to avoid under/overflow at large N
    logm = np.log(np.abs(dx)).sum(axis=1)
    sgn = np.prod(np.sign(dx), axis=1)
    A = sgn[:, None] * sgn[None, :] * np.exp(logm[:, None] - logm[None, :]) / dx
    np.fill_diagonal(A, 0.0)
    np.fill_diagonal(A, -A.sum(axis=1))
    out = [A]
    W = A
    for r in range(2, max_order + 1):
        Wn = r * (A * np.diag(W)[:, None] - W / dx)
        np.fill_diagonal(Wn, 0.0)
        np.fill_diagonal(Wn, -Wn.sum(axis=1))
        out.append(Wn)
        W = Wn
    return out


@dataclass(frozen=True)
class DQMBeam:
    """Condensed DQM beam (see the module docstring), dimensionless in ξ = x/l.

    Attributes
    ----------
    K : (n, n) stiffness of the interior points, multiplied by EI/l⁴.
    g0 : (n,) coupling of the base displacement w₀, multiplied by EI/l⁴.
    gP : (n,) coupling of the tip load P, multiplied by 1/l.
    a : (n,) tip displacement per interior displacement.
    c : tip displacement per base displacement.
    b_per_EI : tip displacement per tip load, times EI/l³ (so b = b_per_EI·l³/EI).
    cond_boundary : condition number of the 4×4 boundary block.
    cond_K : condition number of K.
    """

    n_points: int
    xi: FloatArray
    K: FloatArray
    g0: FloatArray
    gP: FloatArray
    a: FloatArray
    c: float
    b_per_EI: float
    cond_boundary: float
    cond_K: float

    @property
    def n_interior(self) -> int:
        return self.n_points - 4


@lru_cache(maxsize=64)
def dqm_beam(n_points: int) -> DQMBeam:
    """Build (once per N, cached) the condensed DQM clamped–free beam (Eqs. 19–23)."""
    xi = dqm_grid(n_points)
    A, B, C, D = dqm_weights(xi, 4)
    N = n_points
    bnd = np.array([0, 1, N - 2, N - 1])
    inner = np.arange(2, N - 2)
    # boundary rows: w(0) = w0, w'(0) = 0, w''(1) = 0, w'''(1) = -P l^3/EI
    R = np.zeros((4, N))
    R[0, 0] = 1.0
    R[1] = A[0]
    R[2] = B[N - 1]
    R[3] = C[N - 1]
    Rb, Ri = R[:, bnd], R[:, inner]
    Rb_inv = np.linalg.inv(Rb)
    # w_b = Rb^-1 (rhs - Ri w_i),  rhs = [w0, 0, 0, -P l^3/EI]
    T = -Rb_inv @ Ri
    Dii, Dib = D[np.ix_(inner, inner)], D[np.ix_(inner, bnd)]
    K = Dii + Dib @ T
    gP = Dib @ Rb_inv[:, 3]  # times (-P l^3/EI) * EI/l^4 = -P/l  → enters as -(gP/l) P
    tip = 3  # position of w_N in bnd
    a = T[tip]
    # A rigid translation w ≡ w0 is exact in every polynomial basis: impose it exactly
    # (equal to Dib Rb⁻¹ e₁ and Rb⁻¹[tip, 0] up to rounding, which grows like N⁸).
    g0 = -K.sum(axis=1)
    c = float(1.0 - a.sum())
    b_per_EI = float(-Rb_inv[tip, 3])
    return DQMBeam(
        n_points=N,
        xi=xi,
        K=K,
        g0=g0,
        gP=gP,
        a=a,
        c=c,
        b_per_EI=b_per_EI,
        cond_boundary=float(np.linalg.cond(Rb)),
        cond_K=float(np.linalg.cond(K)),
    )


@dataclass(frozen=True)
class StableBeam:
    """The DQM beam for time integration: relative coordinates, spurious modes static.

    With w = w₀·1 + w_r (rigid base motion plus bending; K·1 + g₀ = 0) and the
    real Schur form K = U T Uᵀ ordered so that T₁₁ holds the n₁ real positive
    eigenvalues, the modal coordinates y₁ = U₁ᵀw_r obey

        m ÿ₁ + γẏ₁ + (EI/l⁴) K y₁ = r F_in + (g_P/l) P,   F_in = −m ẅ₀ − γ ẇ₀,
        u = w_tip − w₀ = a·y₁ + ρ (l⁴/EI) F_in + b P,

    where the spurious coordinates y₂ (complex or non-positive (βl)⁴) are held at
    their static value T₂₂ y₂ = U₂ᵀ[(l⁴/EI) F_in 1 + (l³/EI) g_P P] and folded
    into r, g_P, ρ and b. The rigid-body inertia m ẅ₀ acts on every degree of
    freedom (it is in F_in), so only the relative inertia of modes the grid does
    not resolve is dropped; statics are exact.

    Attributes
    ----------
    K : (n₁, n₁) T₁₁, multiplied by EI/l⁴.
    r : (n₁,) load vector of the inertial line load F_in.
    gP : (n₁,) coupling of the tip load P, multiplied by 1/l.
    a : (n₁,) bending deflection per modal coordinate.
    one : (n₁,) U₁ᵀ1, the rigid translation in modal coordinates (initial conditions).
    rho : bending deflection per (l⁴/EI) F_in (static feed-through of y₂).
    b_per_EI : bending deflection per tip load, times EI/l³.
    n_static : number of spurious eigenvalues held static.
    """

    n_points: int
    K: FloatArray
    r: FloatArray
    gP: FloatArray
    a: FloatArray
    one: FloatArray
    rho: float
    b_per_EI: float
    n_static: int
    cond_K: float

    @property
    def n_dof(self) -> int:
        return int(self.K.shape[0])


@lru_cache(maxsize=64)
def dqm_beam_stable(n_points: int) -> StableBeam:
    """The condensed DQM beam of :func:`dqm_beam` in the stable form of :class:`StableBeam`.

    The δ-free collocation K is not symmetric. For N ≥ 11 a few of its
    eigenvalues (βl)⁴ come in complex pairs (N = 11: one pair, 21: two, 41:
    four); as modes of m ẅ + γẇ + (EI/l⁴)Kw they grow like
    exp(√(EI/ml⁴)·|Im √λ|·t) ≈ exp(10⁵…10⁸ s⁻¹ · t), far faster than γ/2m damps,
    so a time integration of the raw system (Eqs. 22–24) diverges for N ≥ 11.
    The physical eigenvalues are real and accurate (:func:`natural_frequencies`).
    The orthogonal Schur basis avoids an ill-conditioned eigenvector basis.
    For N ≤ 9 nothing is held static and the system equals the raw one.
    """
    import scipy.linalg

    raw = dqm_beam(n_points)
    n = raw.K.shape[0]

    def good(re: float, im: float) -> bool:
        return bool(abs(im) <= 1e-8 * abs(re) and re > 0)

    T, U, n1 = scipy.linalg.schur(raw.K, output="real", sort=good)
    U1, U2 = U[:, :n1], U[:, n1:]
    T11, T12, T22 = T[:n1, :n1], T[:n1, n1:], T[n1:, n1:]
    one = np.ones(n)
    r = U1.T @ one
    gP = U1.T @ raw.gP
    a = U1.T @ raw.a
    rho, b_per_EI = 0.0, raw.b_per_EI
    if n1 < n:
        S1 = np.linalg.solve(T22, U2.T @ one)
        SP = np.linalg.solve(T22, U2.T @ raw.gP)
        r = r - T12 @ S1
        gP = gP - T12 @ SP
        a2 = U2.T @ raw.a
        rho = float(a2 @ S1)
        b_per_EI = raw.b_per_EI + float(a2 @ SP)
    return StableBeam(
        n_points=n_points,
        K=T11,
        r=r,
        gP=gP,
        a=a,
        one=U1.T @ one,
        rho=rho,
        b_per_EI=b_per_EI,
        n_static=int(n - n1),
        cond_K=float(np.linalg.cond(T11)),
    )


def natural_frequencies(c: Cantilever, n_modes: int, n_points: int = 21) -> dict[str, FloatArray]:
    """Natural frequencies of the free (no cell, base fixed) cantilever from DQM.

    Solves the generalised eigenproblem K φ = (βl)⁴ φ of the condensed system;
    ω = (βl)² √(EI/(m l⁴)).

    Returns
    -------
    dict with ``mode`` (1…K), ``beta_l`` and ``frequency_Hz``.
    """
    beam = dqm_beam(n_points)
    if n_modes > beam.n_interior:
        raise ValueError(
            f"modes = {n_modes}: DQM with N = {n_points} points resolves at most "
            f"{beam.n_interior} modes (N − 4); raise dqm_points"
        )
    ev = np.linalg.eigvals(beam.K)
    ev = np.sort(ev.real[np.abs(ev.imag) <= 1e-9 * np.abs(ev)])
    ev = ev[ev > 0][:n_modes]
    p = beam_properties(c)
    beta_l = ev**0.25
    omega = beta_l**2 * np.sqrt(p.EI_N_m2 / (p.mass_per_length_kg_per_m * p.length_m**4))
    return {
        "mode": np.arange(1, len(ev) + 1),
        "beta_l": beta_l,
        "frequency_Hz": omega / (2 * np.pi),
    }
