"""Cell constitutive model: brush layer in series with a standard linear solid.

Implements Eqs. 1–12 of the source paper (Multi-Channel Signals in Dynamic
Force-Clamp Mode of Microcantilever Sensors for Detecting Cellular Peripheral
Brush), vectorised over cells by NumPy broadcasting: every function takes
arrays (or scalars) and returns arrays of the broadcast shape.

Model, side by side (RHEOS style)
---------------------------------
parameters
    brush: density C [m⁻²], segmental stiffness k_b1 (stage 1) and k_b2
    (stage 2) [N/m], length l_b [m], critical brush strain ε_c [-];
    area ratio λ [-]; intracellular length l_v [m]; SLS e₀, e₁ [Pa], α [s⁻¹].
brush modulus (Eq. 1)
    E_b = C k_b l_b.
operators (Eq. 8)
    σ + p₁σ̇ = q₀ε + q₁ε̇ with ε the total cell strain Δd/(l_b + l_v).
relaxation function (Eq. 10)
    E*(t) = e₀ᵢ + e₁ᵢ exp(−αᵢ t), e₀ᵢ = q₀, e₁ᵢ = q₁/p₁ − q₀, αᵢ = 1/p₁.
complex modulus (Eq. 12)
    E*(iω) = (q₀ + iωq₁)/(1 + iωp₁); storage E′, loss E″.

Eq. 8 is written with E₁, E₂, η₁, which diverge for an elastic cell (e₁ → 0
gives E₁ → ∞). Substituting E₂ = e₀ + e₁, E₁E₂/(E₁+E₂) = e₀,
E₁ + E₂ = E₂²/e₁, η₁ = E₂²/(e₁α) gives the same operators in a form that stays
finite for every e₁ ≥ 0 and for K = λE_b → ∞ (with r = (l_b + l_v)/l_v):

    p₁ = (K + E₂) / (α (K + e₀)),
    q₀ = r K e₀ / (K + e₀),
    q₁ = r K E₂ / (α (K + e₀)).

Decisions (MODEL.md §3)
-----------------------
* No brush is the SLS alone: the limit λE_b → ∞, l_b → 0 of Eq. 8, so that
  p₁ = 1/α, q₀ = e₀, q₁ = (e₀ + e₁)/α with the strain over l_v. A cell has no
  brush when its density or its brush length is zero.
* Two stages, tensile/compressive (revised Decision): the brush stress is
  continuous at the critical brush strain. Stage 1 has modulus
  E_b1 = C k_b1 l_b for −ε_ct ≤ ε_b ≤ ε_c, stage 2 the tangent
  E_b2 = C k_b2 l_b beyond either end (compression positive). The law is
  symmetric, ε_ct = ε_c, unless the scene gives ``[cell]
  critical_brush_strain_tensile`` (one value for every cell; ∞ keeps tension
  in stage 1, the law before the revision). The brush strain is
  ε_b = σ/(λE_b1) in stage 1, so the stage is a function of the stress alone:
  stage 2 in compression when σ > σ_c = λE_b1 ε_c, in tension when
  σ < −σ_ct = −λE_b1 ε_ct. Beyond them ε_b = σ/(λE_b2) ± ε_c(1 − E_b1/E_b2)
  (ε_ct in tension, sign of the side), and Eq. 6 becomes the affine law
  σ + p₁σ̇ = q₀(ε − ε_s) + q₁ε̇ with the operators of E_b2 and the strain shift
  ε_s = ±(l_v/(l_b+l_v))·ε_c(1 − E_b1/E_b2) (printed; l_b in place of l_v when
  consistent, below).
* Eq. 5 → 6, series strain (``[cell] series_strain``): Eq. 5 gives
  ε_v = ((l_b+l_v)/l_v)ε − (l_b/l_v)ε_b; the printed Eq. 6 (and so Eq. 8)
  drops the factor l_b/l_v. ``"printed"`` (default) uses Eq. 8 as printed,
  i.e. the brush modulus K = λE_b in the operators; ``"consistent"`` carries
  Eq. 5 through: with E_b = C k_b l_b the brush compliance seen over l_v is
  1/(λ C k_b l_v), i.e. the operators of Eq. 8 with the series modulus
  K_s = K l_v/l_b = λ C k_b l_v (:func:`series_brush_modulus`), and the stage
  shift scales with l_b/(l_b+l_v). The brush length then acts only through the
  strain normalisation and the critical strain. The stage condition (the brush's
  own law, σ_c = λE_b1 ε_c) is the same in both.
* Double brush (§4.2, Sokolov): long (C_long, l_long) and short
  (C_short, l_short) brushes share k_b; l_b = l_long, E_b1 = C_long k_b l_long,
  E_b2 = (C_long + C_short) k_b l_long, ε_c = 1 − l_short/l_long.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    "CellLaw",
    "CellParams",
    "POWER_LAW_FIELDS",
    "STAGE_1",
    "STAGE_2_COMPRESSION",
    "STAGE_2_TENSION",
    "STAGE_LABELS",
    "StageOperators",
    "brush_modulus_Pa",
    "complex_modulus_Pa",
    "double_brush",
    "operators",
    "relaxation_function_Pa",
    "relaxation_parameters",
    "series_brush_modulus",
    "sls_from_spring_dashpot",
    "sls_storage_loss_modulus_Pa",
    "spring_dashpot_from_sls",
    "stage_operators",
    "storage_loss_modulus_Pa",
]


def _f(x: ArrayLike) -> FloatArray:
    return np.asarray(x, dtype=np.float64)


# --------------------------------------------------------------------------- SLS (Eqs. 2–3)
def sls_from_spring_dashpot(
    E1_Pa: ArrayLike, E2_Pa: ArrayLike, eta1_Pa_s: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Relaxation-function parameters of the SLS of Eq. 2 (text below Eq. 3).

    Returns ``(e0_Pa, e1_Pa, alpha_per_s)`` with e₀ = E₁E₂/(E₁+E₂),
    e₁ = E₂²/(E₁+E₂), α = (E₁+E₂)/η₁.
    """
    E1, E2, eta1 = _f(E1_Pa), _f(E2_Pa), _f(eta1_Pa_s)
    s = E1 + E2
    return E1 * E2 / s, E2**2 / s, s / eta1


def spring_dashpot_from_sls(
    e0_Pa: ArrayLike, e1_Pa: ArrayLike, alpha_per_s: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Inverse of :func:`sls_from_spring_dashpot`: ``(E1_Pa, E2_Pa, eta1_Pa_s)``.

    E₂ = e₀ + e₁, E₁ = e₀(e₀ + e₁)/e₁, η₁ = (E₁ + E₂)/α. E₁ and η₁ are infinite
    for an elastic cell (e₁ = 0).
    """
    e0, e1, alpha = _f(e0_Pa), _f(e1_Pa), _f(alpha_per_s)
    E2 = e0 + e1
    with np.errstate(divide="ignore"):
        E1 = e0 * E2 / e1
        eta1 = (E1 + E2) / alpha
    return E1, E2, eta1


def sls_storage_loss_modulus_Pa(
    omega_rad_per_s: ArrayLike, e0_Pa: ArrayLike, e1_Pa: ArrayLike, alpha_per_s: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Storage and loss modulus of the SLS of Eq. 3 in its relaxation-function form.

    E′ = e₀ + e₁ω²/(α² + ω²), E″ = e₁αω/(α² + ω²) (the real and imaginary parts of
    e₀ + e₁ iω/(α + iω); Eq. 12b with the operators of the SLS alone).
    """
    w, e0, e1, a = omega_rad_per_s, e0_Pa, e1_Pa, alpha_per_s
    den = a * a + w * w
    return e0 + e1 * w * w / den, e1 * a * w / den


# --------------------------------------------------------------------------- brush (Eq. 1)
def brush_modulus_Pa(
    brush_density_per_m2: ArrayLike,
    brush_stiffness_N_per_m: ArrayLike,
    brush_length_m: ArrayLike,
) -> FloatArray:
    """Elastic modulus of the brush layer, E_b = C k_b l_b (Eq. 1)."""
    return _f(brush_density_per_m2) * _f(brush_stiffness_N_per_m) * _f(brush_length_m)


def double_brush(
    long_density_per_m2: ArrayLike,
    long_length_m: ArrayLike,
    short_density_per_m2: ArrayLike,
    short_length_m: ArrayLike,
    brush_stiffness_N_per_m: ArrayLike,
) -> dict[str, FloatArray]:
    """Two-stage parameters of a double brush (paper §4.2; MODEL.md §3).

    The long brush alone carries load until its compression reaches
    l_long − l_short, then both do. A cell without short brushes
    (``short_density_per_m2 == 0``) is single-stage.

    Returns
    -------
    dict
        ``brush_density_per_m2`` (C_long), ``brush_stiffness_N_per_m`` (k_b),
        ``brush_length_m`` (l_long), ``brush_stiffness_stage2_N_per_m``
        (k_b (C_long + C_short)/C_long, so that C k_b2 l_b = E_b2) and
        ``critical_brush_strain`` (1 − l_short/l_long; ∞ without short brush).
    """
    cl, ll, cs, ls, kb = map(
        _f,
        (
            long_density_per_m2,
            long_length_m,
            short_density_per_m2,
            short_length_m,
            brush_stiffness_N_per_m,
        ),
    )
    cl, ll, cs, ls, kb = np.broadcast_arrays(cl, ll, cs, ls, kb)
    has_short = cs > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        kb2 = np.where(has_short, kb * (cl + cs) / cl, kb)
        eps_c = np.where(has_short, 1.0 - ls / ll, np.inf)
    return {
        "brush_density_per_m2": cl.copy(),
        "brush_stiffness_N_per_m": kb.copy(),
        "brush_length_m": ll.copy(),
        "brush_stiffness_stage2_N_per_m": kb2,
        "critical_brush_strain": eps_c,
    }


# --------------------------------------------------------------------------- operators (Eq. 8)
def operators(
    effective_brush_modulus_Pa: ArrayLike,
    e0_Pa: ArrayLike,
    e1_Pa: ArrayLike,
    alpha_per_s: ArrayLike,
    brush_length_m: ArrayLike,
    cell_length_m: ArrayLike,
    *,
    xp=np,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Differential operators p₁, q₀, q₁ of the cell law σ + p₁σ̇ = q₀ε + q₁ε̇ (Eqs. 7–8).

    Parameters
    ----------
    effective_brush_modulus_Pa
        K = λE_b (Eqs. 1, 4). ``np.inf`` is the no-brush limit; pass
        ``brush_length_m = 0`` with it to get the SLS of Eq. 2 exactly.
    e0_Pa, e1_Pa, alpha_per_s
        Intracellular SLS relaxation function E_v = e₀ + e₁exp(−αt) (Eq. 3).
    brush_length_m, cell_length_m
        l_b and l_v; the total strain is Δd/(l_b + l_v) (Eq. 5).
    xp
        Array namespace: ``numpy`` (any K ∈ (0, ∞]) or ``pytensor.tensor``
        (finite K: the likelihood's stage 1).

    Returns
    -------
    p1_s, q0_Pa, q1_Pa_s : ndarray
        Eq. 8, written in e₀, e₁, α (see the module docstring).
    """
    if xp is np:
        K, e0, e1, alpha = map(_f, (effective_brush_modulus_Pa, e0_Pa, e1_Pa, alpha_per_s))
        lb, lv = _f(brush_length_m), _f(cell_length_m)
    else:
        K, e0, e1, alpha = effective_brush_modulus_Pa, e0_Pa, e1_Pa, alpha_per_s
        lb, lv = brush_length_m, cell_length_m
    r = (lb + lv) / lv
    E2 = e0 + e1
    if xp is np:
        finite = np.isfinite(K)
        Kf = np.where(finite, K, 1.0)
        # fractions K/(K+e0) and (K+E2)/(K+e0), with their K → ∞ limits
        frac = np.where(finite, Kf / (Kf + e0), 1.0)
        ratio = np.where(finite, (Kf + E2) / (Kf + e0), 1.0)
    else:
        frac = K / (K + e0)
        ratio = (K + E2) / (K + e0)
    p1 = ratio / alpha
    q0 = r * frac * e0
    q1 = r * frac * E2 / alpha
    return p1, q0, q1


def relaxation_parameters(
    p1_s: ArrayLike, q0_Pa: ArrayLike, q1_Pa_s: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Cell relaxation-function parameters ``(e0i_Pa, e1i_Pa, alphai_per_s)`` (Eq. 10)."""
    p1, q0, q1 = _f(p1_s), _f(q0_Pa), _f(q1_Pa_s)
    return q0, q1 / p1 - q0, 1.0 / p1


def relaxation_function_Pa(
    t_s: ArrayLike, e0i_Pa: ArrayLike, e1i_Pa: ArrayLike, alphai_per_s: ArrayLike
) -> FloatArray:
    """Relaxation function E*ᵢ(t) = e₀ᵢ + e₁ᵢ exp(−αᵢt) (Eq. 10)."""
    return _f(e0i_Pa) + _f(e1i_Pa) * np.exp(-_f(alphai_per_s) * _f(t_s))


def complex_modulus_Pa(
    omega_rad_per_s: ArrayLike, p1_s: ArrayLike, q0_Pa: ArrayLike, q1_Pa_s: ArrayLike
) -> NDArray[np.complex128]:
    """Complex modulus E*(iω) = Q(iω)/P(iω) = (q₀ + iωq₁)/(1 + iωp₁) (Eqs. 11–12a)."""
    w = _f(omega_rad_per_s)
    return (_f(q0_Pa) + 1j * w * _f(q1_Pa_s)) / (1.0 + 1j * w * _f(p1_s))


def storage_loss_modulus_Pa(
    omega_rad_per_s: ArrayLike, p1_s: ArrayLike, q0_Pa: ArrayLike, q1_Pa_s: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Storage and loss modulus (Eq. 12b).

    E′ = (q₀ + p₁q₁ω²)/(1 + p₁²ω²), E″ = (q₁ − p₁q₀)ω/(1 + p₁²ω²).
    """
    w, p1, q0, q1 = map(_f, (omega_rad_per_s, p1_s, q0_Pa, q1_Pa_s))
    den = 1.0 + (p1 * w) ** 2
    return (q0 + p1 * q1 * w**2) / den, (q1 - p1 * q0) * w / den


def series_brush_modulus(
    effective_brush_modulus_Pa, brush_length_m, cell_length_m, series_strain: str = "printed"
):
    """The brush modulus that enters Eq. 8 (Decision Eq. 5 → 6, MODEL.md §3).

    ``"printed"``: K = λE_b itself. ``"consistent"``: K l_v/l_b = λ C k_b l_v, the
    brush spring (stiffness λ C k_b per unit area) seen over the strain length
    l_v. Any array namespace (plain arithmetic); K = ∞ (no brush) stays ∞.
    """
    if series_strain == "printed":
        return effective_brush_modulus_Pa
    if series_strain == "consistent":
        return effective_brush_modulus_Pa * cell_length_m / brush_length_m
    raise ValueError(f"series_strain = {series_strain!r}; expected 'printed' or 'consistent'")


@dataclass(frozen=True)
class CellLaw:
    """Scene-wide choices of the cell law (MODEL.md §3; scene ``[cell]``).

    ``series_strain``: ``"printed"`` (Eq. 8 as printed) or ``"consistent"``
    (Eq. 5 carried through). ``critical_brush_strain_tensile``: the brush strain
    beyond which a stretched brush enters stage 2 (``None``: each cell's own
    ε_c, the symmetric law; ``inf``: tension stays in stage 1).
    """

    series_strain: str = "printed"
    critical_brush_strain_tensile: float | None = None

    def __post_init__(self):
        if self.series_strain not in ("printed", "consistent"):
            raise ValueError(
                f"series_strain = {self.series_strain!r}; expected 'printed' or 'consistent'"
            )
        t = self.critical_brush_strain_tensile
        if t is not None and not t > 0:
            raise ValueError(f"critical_brush_strain_tensile = {t!r}; expected a value > 0")

    @classmethod
    def of(cls, cell_defaults) -> CellLaw:
        """The law of a scene's ``[cell]`` table (:class:`brushmap.scene.CellDefaults`)."""
        return cls(
            series_strain=cell_defaults.series_strain,
            critical_brush_strain_tensile=cell_defaults.critical_brush_strain_tensile,
        )


# --------------------------------------------------------------------------- parameter set
#: Optional per-cell arrays of the intracellular power law (MODEL.md §12).
POWER_LAW_FIELDS = ("power_law_modulus_Pa", "power_law_exponent", "newtonian_viscosity_Pa_s")


@dataclass(frozen=True)
class CellParams:
    """Parameters of a set of cells (arrays broadcast to one shape ``(n_cells,)``).

    Units are in the names (MODEL.md §1). A cell has a brush when both
    ``brush_density_per_m2`` and ``brush_length_m`` are positive; otherwise it is
    the SLS alone (Decision, MODEL.md §3). A single-stage cell has
    ``brush_stiffness_stage2_N_per_m == brush_stiffness_N_per_m`` or
    ``critical_brush_strain == inf``.
    """

    brush_density_per_m2: FloatArray
    brush_stiffness_N_per_m: FloatArray
    brush_length_m: FloatArray
    brush_stiffness_stage2_N_per_m: FloatArray
    critical_brush_strain: FloatArray
    area_ratio: FloatArray
    cell_length_m: FloatArray
    e0_Pa: FloatArray
    e1_Pa: FloatArray
    alpha_per_s: FloatArray
    #: the intracellular power law per cell (MODEL.md §12), ``None`` for SLS cells: only
    #: the power-law route reads them (:mod:`brushmap.forward.power_law_segmented`)
    power_law_modulus_Pa: FloatArray | None = None
    power_law_exponent: FloatArray | None = None
    newtonian_viscosity_Pa_s: FloatArray | None = None

    @classmethod
    def from_arrays(cls, **kw: ArrayLike) -> CellParams:
        """Build from keyword arrays; ``brush_stiffness_stage2_N_per_m`` defaults to
        ``brush_stiffness_N_per_m`` and ``critical_brush_strain`` to ∞. The power-law
        arrays (:data:`POWER_LAW_FIELDS`) are optional and stay ``None`` when not given."""
        kw = dict(kw)
        kw.setdefault("brush_stiffness_stage2_N_per_m", kw["brush_stiffness_N_per_m"])
        kw.setdefault("critical_brush_strain", np.inf)
        names = [f.name for f in fields(cls)]
        unknown = set(kw) - set(names)
        if unknown:
            raise TypeError(f"unknown cell parameters: {sorted(unknown)}")
        names = [n for n in names if n not in POWER_LAW_FIELDS or kw.get(n) is not None]
        arrs = np.broadcast_arrays(*[np.atleast_1d(_f(kw[n])) for n in names])
        return cls(**{n: np.array(a, dtype=np.float64) for n, a in zip(names, arrs, strict=True)})

    @property
    def n_cells(self) -> int:
        return int(self.e0_Pa.shape[0])

    @property
    def has_power_law(self) -> bool:
        """The cells carry power-law parameters (MODEL.md §12)."""
        return self.power_law_modulus_Pa is not None

    def take(self, index: ArrayLike) -> CellParams:
        """The cells at ``index`` (integer or boolean array)."""
        return CellParams(
            **{
                f.name: (None if getattr(self, f.name) is None else getattr(self, f.name)[index])
                for f in fields(self)
            }
        )

    def as_dict(self) -> dict[str, FloatArray]:
        return {
            f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None
        }

    @property
    def has_brush(self) -> NDArray[np.bool_]:
        return (self.brush_density_per_m2 > 0) & (self.brush_length_m > 0)

    @property
    def two_stage(self) -> NDArray[np.bool_]:
        """Cells whose brush law has a reachable second stage in compression."""
        return (
            self.has_brush
            & np.isfinite(self.critical_brush_strain)
            & (self.brush_stiffness_stage2_N_per_m != self.brush_stiffness_N_per_m)
        )

    @property
    def brush_modulus_Pa(self) -> FloatArray:
        """E_b1 (Eq. 1), stage 1; zero without brush."""
        return np.where(
            self.has_brush,
            brush_modulus_Pa(
                self.brush_density_per_m2, self.brush_stiffness_N_per_m, self.brush_length_m
            ),
            0.0,
        )

    @property
    def effective_brush_modulus_Pa(self) -> FloatArray:
        """λE_b1 (Eqs. 1, 4), stage 1; ∞ without brush (the SLS limit)."""
        return np.where(self.has_brush, self.area_ratio * self.brush_modulus_Pa, np.inf)

    def stage_operators(self, law: CellLaw | None = None) -> StageOperators:
        return stage_operators(self, law)


#: Stage indices of :class:`StageOperators`: stage 1, stage 2 in compression
#: (σ > σ_c), stage 2 in tension (σ < −σ_ct).
STAGE_1, STAGE_2_COMPRESSION, STAGE_2_TENSION = 0, 1, 2
#: Stage labels as reported (``QuasiStatic.stage``): 1, 2 and −2.
STAGE_LABELS = np.array([1, 2, -2], dtype=np.int8)


@dataclass(frozen=True)
class StageOperators:
    """Operators of the brush stages, each of shape ``(3, n_cells)`` (Eq. 8).

    Stage index ``i`` (:data:`STAGE_1`, :data:`STAGE_2_COMPRESSION`,
    :data:`STAGE_2_TENSION`) obeys σ + p₁σ̇ = q₀(ε − ε_s) + q₁ε̇. Stage 1 holds
    while −σ_ct ≤ σ ≤ σ_c, stage 2 in compression while σ > σ_c
    (``critical_stress_Pa``), stage 2 in tension while σ < −σ_ct
    (``tensile_critical_stress_Pa``); ∞ for single-stage cells (and for the
    tension side of a law without a tensile stage).
    """

    p1_s: FloatArray
    q0_Pa: FloatArray
    q1_Pa_s: FloatArray
    strain_shift: FloatArray
    critical_stress_Pa: FloatArray
    tensile_critical_stress_Pa: FloatArray
    total_length_m: FloatArray

    @property
    def n_stages(self) -> int:
        return int(self.p1_s.shape[0])

    def scaled(self, factor: ArrayLike) -> StageOperators:
        """The operators with q₀, q₁ times ``factor`` (per cell): the modulus the law acts
        with under a curved tip (:func:`tip_stage_operators`)."""
        f = np.asarray(factor, dtype=np.float64)
        return replace(self, q0_Pa=self.q0_Pa * f, q1_Pa_s=self.q1_Pa_s * f)

    def select(self, stage: NDArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(p₁, q₀, q₁, ε_s) of each cell's stage index ``stage`` (n_cells,)."""
        if not np.any(stage):  # all in stage 1 (the common case): rows, no gather
            return self.p1_s[0], self.q0_Pa[0], self.q1_Pa_s[0], self.strain_shift[0]
        idx = np.arange(stage.shape[0])
        return (
            self.p1_s[stage, idx],
            self.q0_Pa[stage, idx],
            self.q1_Pa_s[stage, idx],
            self.strain_shift[stage, idx],
        )

    def bounds(self, stage: NDArray, cells: NDArray | None = None) -> tuple[FloatArray, FloatArray]:
        """Stress interval (lower, upper) in which each cell stays in stage ``stage``
        (for the cells at index ``cells``, default all)."""
        sc, st = self.critical_stress_Pa, self.tensile_critical_stress_Pa
        if cells is not None:
            sc, st = sc[cells], st[cells]
        inf = np.full_like(sc, np.inf)
        lower = np.where(stage == STAGE_1, -st, np.where(stage == STAGE_2_COMPRESSION, sc, -inf))
        upper = np.where(stage == STAGE_1, sc, np.where(stage == STAGE_2_COMPRESSION, inf, -st))
        return lower, upper

    @staticmethod
    def next_stage(stage: NDArray, upward: NDArray) -> NDArray:
        """Stage entered when σ leaves ``stage`` through its upper (``upward``) or lower bound."""
        return np.where(
            stage == STAGE_1,
            np.where(upward, STAGE_2_COMPRESSION, STAGE_2_TENSION),
            STAGE_1,
        )

    def stage_of(self, sigma: FloatArray) -> NDArray:
        """Stage index of stress ``sigma`` (n_cells,)."""
        with np.errstate(invalid="ignore"):
            return np.where(
                sigma > self.critical_stress_Pa,
                STAGE_2_COMPRESSION,
                np.where(sigma < -self.tensile_critical_stress_Pa, STAGE_2_TENSION, STAGE_1),
            ).astype(np.int64)


def tip_stage_operators(
    cell: CellParams, law: CellLaw | None = None, curved: bool = False
) -> StageOperators:
    """Stage operators as a tip acts with them (MODEL.md §10).

    **Decision (the cell's Young's modulus under a curved tip):** the series modulus of
    the brush and the intracellular SLS, i.e. Eq. 8's operators times l_v/(l_b + l_v):
    relaxed K e₀/(K + e₀), glassy K E₂/(K + E₂), rate αᵢ. The factor (l_b + l_v)/l_v of
    Eq. 8 converts the column's strain over l_v into its strain over l_b + l_v; a Hertz,
    Sneddon or Bilodeau contact has no such length, so it is taken out. With it the brush
    length cancels from every feature at fixed λE_b under every tip, as it does for the
    column, and the likelihood's series moduli (a, g, αᵢ) are exactly the forward's
    (:func:`brushmap.inference.steady_pt.series_moduli`). The column (``curved`` False)
    keeps Eq. 8 as it is.
    """
    ops = stage_operators(cell, law)
    if not curved:
        return ops
    return ops.scaled(cell.cell_length_m / ops.total_length_m)


def stage_operators(cell: CellParams, law: CellLaw | None = None) -> StageOperators:
    """Operators of the brush stages with the continuity shifts (Decisions, MODEL.md §3)."""
    law = law or CellLaw()
    has = cell.has_brush
    lb = np.where(has, cell.brush_length_m, 0.0)
    lv = cell.cell_length_m
    K1 = cell.effective_brush_modulus_Pa
    K2 = np.where(
        has,
        cell.area_ratio
        * brush_modulus_Pa(
            cell.brush_density_per_m2, cell.brush_stiffness_stage2_N_per_m, cell.brush_length_m
        ),
        np.inf,
    )
    differs = has & (cell.brush_stiffness_stage2_N_per_m != cell.brush_stiffness_N_per_m)
    eps_t = cell.critical_brush_strain
    if law.critical_brush_strain_tensile is not None:
        eps_t = np.full_like(eps_t, law.critical_brush_strain_tensile)
    two = cell.two_stage
    two_t = differs & np.isfinite(eps_t)
    K2 = np.where(two | two_t, K2, K1)
    with np.errstate(invalid="ignore", divide="ignore"):
        Ks = [
            np.where(has, series_brush_modulus(K, lb, lv, law.series_strain), np.inf)
            for K in (K1, K2)
        ]
    # stage 2 has one modulus on both sides; without any two-stage cell it is stage 1's
    rows = [Ks[0], Ks[1]] if (two | two_t).any() else [Ks[0]]
    p1, q0, q1 = (
        x[[0, -1, -1]]
        for x in operators(np.stack(rows), cell.e0_Pa, cell.e1_Pa, cell.alpha_per_s, lb, lv)
    )
    L = lb + lv
    # the shift of ε_v by the brush's offset in stage 2, as a total strain: printed Eq. 6
    # subtracts ε_b itself from ε_v (l_v/L), Eq. 5 subtracts (l_b/l_v) ε_b (l_b/L)
    share = lv / L if law.series_strain == "printed" else lb / L
    with np.errstate(invalid="ignore", divide="ignore"):
        eps_off = np.where(two, cell.critical_brush_strain * (1.0 - K1 / K2), 0.0)
        eps_off_t = np.where(two_t, eps_t * (1.0 - K1 / K2), 0.0)
        sigma_c = np.where(two, K1 * cell.critical_brush_strain, np.inf)
        sigma_ct = np.where(two_t, K1 * eps_t, np.inf)
    shift = np.stack([np.zeros_like(L), share * eps_off, -share * eps_off_t])
    return StageOperators(p1, q0, q1, shift, sigma_c, sigma_ct, L)
