"""The intracellular power law on the steady route of measured (``segmented``) protocols.

MODEL.md §12: ``[cell] intracellular = "power_law"`` makes the intracellular structure
E(t) = E₀ (t/t₀)^(−β) (t₀ = 1 s), E*(ω) = E₀ Γ(1−β)(iωt₀)^β + iωμ
(:mod:`brushmap.forward.power_law`), in series with the brush as Eq. 8 does for the SLS.
It has no ODE form, so the closed forms of :mod:`brushmap.forward.segmented_steady` do not
apply; this module computes the same features by Lee–Radok product integration
(:func:`brushmap.forward.lee_radok_quadrature.lee_radok_series_path`) and the modulations
in the frequency domain.

What it computes (every shape: column, sphere, cone, pyramid)
------------------------------------------------------------
``qs_force_N``
    the approach from the contact point at the segment's velocity with the lever in
    series and the brush spring in series (stage 1), on nodes uniform in the indentation
    up to δ* (``[measured] qs_indentation_m``): the force at the last node. NaN, flagged,
    where the force there exceeds the trigger setpoint (the approach stops first; as
    :func:`brushmap.forward.segmented_steady.reaches_indentation`).
operating indentation δ₀
    the approach on nodes uniform in force up to the trigger F_sp, then the
    constant-force pauses before the first modulation as a creep at F_sp (hold nodes
    graded toward the pause's start, where the power law creeps fastest), the same
    history throughout.
modulations
    linearised about δ₀ (Alcaraz et al. 2003, MODEL.md §10): the tip impedance
    Z = n c δ₀ⁿ⁻¹ E_series*(iω) with E_series* = K E_v*/(K + E_v*) for a curved tip (the
    series Young's modulus of :func:`brushmap.forward.segmented_steady.young_moduli`) and
    Z = S E_cell*/L with E_cell* = r K E_v*/(K + E_v*) for the column (Eq. 8's strain
    over L = l_b + l_v, r = L/l_v; :func:`brushmap.forward.power_law.series_complex_modulus_Pa`),
    then U = A (H_A/(1 + H_P Z) − 1) with the lever's coefficients — exactly what the SLS
    route does per shape, with the power law's E_v* in place of the SLS's.

In Lee–Radok variables the column is the tip law with c = S, n = 1, the kernel r E_v/L
and the brush r K/L (σ = E_cell ⊛ d(δ/L)); a curved tip has its c, n, the kernel E_v and
the brush K (K the series brush modulus of ``[cell] series_strain``).

Decisions
---------
* **Stage 1 only** (as the SLS curved route): a two-stage cell whose stress reaches σ_c
  — the mean contact pressure F/A(δ) at the trigger or at the top of a modulation about
  δ₀ (curved tip), F/S with the modulation's force amplitude (column) — is refused with a
  route error; the power law has no closed form for a stage switch inside the history.
* **Protocols served:** an approach that ends at a trigger setpoint, constant-force
  pauses before the first modulation, modulations (segments after the first modulation
  do not move δ₀: the linearisation is about the crept indentation). A constant-height
  hold (``relax_*`` features) is refused: its relaxation of a power law is not one
  exponential, and the relax features are defined by one.
* **Grid** (:data:`APPROACH_NODES`, :data:`PAUSE_NODES`, :data:`PAUSE_GRADING`): measured
  in ``benchmarks/bench_power_law.py`` and ``docs/power_law.md`` (error against grid
  size, the order, the default's error).
* The route serves ``steady`` and ``auto`` (``auto`` has no other route to fall back to:
  the exact LTI route needs an ODE form, MODEL.md §12); every other route refuses
  (:func:`refuse_power_law`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..scene import Scene
from .cell import CellLaw, CellParams, series_brush_modulus
from .lee_radok_quadrature import (
    NODE_FORCE,
    NODE_HOLD,
    NODE_INDENTATION,
    RelaxationKernel,
    lee_radok_series_path,
)
from .power_law import complex_modulus_Pa, series_complex_modulus_Pa
from .system import RouteError

FloatArray = NDArray[np.float64]

__all__ = [
    "APPROACH_NODES",
    "PAUSE_GRADING",
    "PAUSE_NODES",
    "PowerLawGrid",
    "kernel_segmented_features",
    "power_law_cells",
    "power_law_segmented_features",
    "refuse_power_law",
]

#: Nodes of each approach run (to δ* and to the trigger), uniform in δ or in F. Measured
#: (``benchmarks/bench_power_law.py``, docs/power_law.md): the error falls as M^−(2−β)
#: (the kernel's singularity at lag 0 against a history that is not smooth at the
#: contact); M = 64 errs by 7e-5 in ``qs_force_N`` on the shared map's scene.
APPROACH_NODES = 64
#: Hold nodes of a constant-force pause, τ_i = T (i/N)^g (measured: 3.7e-5 in δ₀ with 64).
PAUSE_NODES = 64
#: Grading exponent g of the hold nodes toward the pause's start, where the power law
#: creeps fastest (measured at β = 0.25: g = 1.5 errs 1.9× less than g = 3).
PAUSE_GRADING = 1.5


@dataclass(frozen=True)
class PowerLawGrid:
    """Node counts of the quadrature (defaults: the measured module constants)."""

    approach_nodes: int = APPROACH_NODES
    pause_nodes: int = PAUSE_NODES
    pause_grading: float = PAUSE_GRADING

    def __post_init__(self):
        if self.approach_nodes < 2 or self.pause_nodes < 1 or not self.pause_grading >= 1:
            raise ValueError("approach_nodes must be >= 2, pause_nodes >= 1 and pause_grading >= 1")


def refuse_power_law(scene: Scene, what: str, why: str | None = None, *, route_hint=True) -> None:
    """Raise a :class:`RouteError` if ``scene`` has the power-law cell (MODEL.md §12).

    ``what`` names the route or command that cannot serve it, ``why`` the reason (default:
    the route has no ODE form for it); the message is one line and names the law.
    ``route_hint`` adds where the power law is served (a route's refusal; not a command's).
    """
    if scene.cell.intracellular != "power_law":
        return
    reason = why or "MODEL.md §12: the power law has no ODE form"
    hint = (
        "; the power law is served by the steady route of a measured (segmented) protocol: "
        "use route='steady'"
        if route_hint
        else ""
    )
    raise RouteError(f"{what} cannot serve [cell] intracellular = 'power_law' ({reason}){hint}")


def power_law_cells(scene: Scene, cell: CellParams) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(E₀, β, μ) per cell: the cells' own arrays, else the scene's ``[cell]`` values.

    Raises
    ------
    ValueError
        Values outside E₀ > 0, β in [0, 1), μ ≥ 0 (naming the parameter).
    """
    from .power_law import check_parameters

    n = cell.n_cells
    d = scene.cell
    vals = []
    for name in ("power_law_modulus_Pa", "power_law_exponent", "newtonian_viscosity_Pa_s"):
        a = getattr(cell, name)
        if a is None:
            dv = getattr(d, name)
            if dv is None:
                raise ValueError(
                    f"{name}: the cells carry no power-law parameters and the scene's [cell] "
                    "is not a power law"
                )
            a = np.full(n, float(dv))
        vals.append(np.broadcast_to(np.asarray(a, dtype=np.float64), (n,)).copy())
    check_parameters(*vals)
    return vals[0], vals[1], vals[2]


# --------------------------------------------------------------------------- the protocol
@dataclass(frozen=True)
class _Protocol:
    """What the route needs of a segmented scene (module docstring, Decisions)."""

    velocity_m_per_s: float
    setpoint_N: float
    creep_s: float
    spring_constant_N_per_m: float
    setup: object  # SegmentedSetup


def _protocol(scene: Scene) -> _Protocol:
    from .segmented_steady import creep_before_modulations, segmented_setup

    what = "the power-law steady route"
    p = scene.protocol
    if p.kind != "segmented":
        raise RouteError(f"{what} serves a measured (segmented) protocol, not {p.kind!r}")
    segs = p.segments
    if not segs or segs[0].type != "approach":
        raise ValueError(f"scene {scene.name!r}: a segmented protocol must start with an approach")
    if segs[0].setpoint_N is None:
        raise RouteError(
            f"{what}: the approach must end at a trigger setpoint (setpoint_N); an approach "
            "of fixed duration is not served"
        )
    creep, sg = creep_before_modulations(segs)
    if sg is not None:
        raise RouteError(
            f"{what} serves constant-force pauses before the modulations, not a "
            f"{sg.mode} {sg.type} (a constant-height hold of a power law is not one "
            "exponential: no relax_* features)"
        )
    c = segmented_setup(scene)
    return _Protocol(
        float(segs[0].velocity_m_per_s),
        float(segs[0].setpoint_N),
        creep,
        float(c.spring_constant_N_per_m),
        c,
    )


@dataclass(frozen=True)
class _Shape:
    """The cell in the tip's Lee–Radok variables (module docstring)."""

    prefactor: float
    exponent: float
    kernel_scale: FloatArray  # multiplies E_v (column: r/L; curved: 1)
    series_modulus: FloatArray  # K in the same convention (column: rK/L)
    K: FloatArray  # the series brush modulus of Eq. 8 (inf: no brush)
    brush_length_m: FloatArray  # 0 without brush
    cell_length_m: FloatArray
    law: object  # ContactLaw or None (column)
    contact_area_m2: float


def _shape(scene: Scene, cell: CellParams, c) -> _Shape:
    from .contact import contact_law

    law = CellLaw.of(scene.cell)
    has = cell.has_brush
    lb = np.where(has, cell.brush_length_m, 0.0)
    lv = np.asarray(cell.cell_length_m, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        K = np.where(
            has,
            series_brush_modulus(cell.effective_brush_modulus_Pa, lb, lv, law.series_strain),
            np.inf,
        )
    S = float(c.contact_area_m2)
    if scene.contact.shape == "column":
        L = lb + lv
        r = L / lv
        return _Shape(S, 1.0, r / L, r * K / L, K, lb, lv, None, S)
    tip = contact_law(scene.contact)
    one = np.ones(cell.n_cells)
    return _Shape(float(tip.prefactor), float(tip.exponent), one, K, K, lb, lv, tip, S)


def _scaled(kernel: RelaxationKernel, f: FloatArray) -> RelaxationKernel:
    return RelaxationKernel(
        kernel.relaxed_Pa * f,
        kernel.arm_moduli_Pa * f[:, None],
        kernel.arm_rates_per_s,
        kernel.power_law_modulus_Pa * f,
        kernel.power_law_exponent,
        kernel.newtonian_viscosity_Pa_s * f,
    )


def _check_path(path, what: str) -> None:
    """A node without a root, or a path that leaves the floating-point range (e.g. an
    approach that needs 1e14 s to reach the trigger: a pause of 0.5 s no longer moves its
    time), is a route error naming the cell and where its path stopped."""
    bad = ~path.ok | ~np.isfinite(path.force_N[:, -1]) | ~np.isfinite(path.indentation_m[:, -1])
    if bad.any():
        i = int(np.argmax(bad))
        fin = np.isfinite(path.t_s[i]) & np.isfinite(path.indentation_m[i])
        j = int(np.nonzero(fin)[0][-1])
        raise RouteError(
            f"power-law steady route: cell {i}: the Lee–Radok quadrature of the {what} "
            f"stopped at node {j + 1} of {path.t_s.shape[1]} (t = {path.t_s[i, j]:.4g} s, "
            f"indentation {path.indentation_m[i, j]:.4g} m, force {path.force_N[i, j]:.4g} N): "
            f"no root for the next node ({int(bad.sum())} such cells)"
        )


# --------------------------------------------------------------------------- features
def kernel_segmented_features(
    scene: Scene,
    cell: CellParams,
    kernel: RelaxationKernel,
    complex_modulus,
    *,
    grid: PowerLawGrid | None = None,
    names=None,
    extras: dict | None = None,
):
    """The segmented steady features of cells whose intracellular law is ``kernel``.

    The route of the module docstring for any relaxation kernel (the power law, or an
    SLS e₀ + e₁e^{−αt}, which checks it against the closed forms of
    :mod:`brushmap.forward.segmented_steady`), in series with each cell's brush (stage 1).

    Parameters
    ----------
    scene
        A segmented scene (its protocol, lever and contact).
    cell
        The cells (brush, l_v; the intracellular parameters come from ``kernel``).
    kernel
        E_v(t) per cell (n rows), the intracellular law alone in Pa.
    complex_modulus
        ``complex_modulus(omega_rad_per_s)`` → E_v*(iω), complex (n, m) for ω (m,).
    grid
        Node counts (default :class:`PowerLawGrid`).
    names
        Features wanted (default: the scene's).
    extras
        A dict that receives ``operating_indentation_m`` (δ₀), ``trigger_indentation_m``
        and ``impedance_N_per_m`` (Z per modulation, (n, m)).

    Returns
    -------
    FlaggedFeatures

    Raises
    ------
    RouteError
        A protocol the route does not serve, a cell whose stress reaches its critical
        stress (stage 2), a node the quadrature could not bracket.
    """
    from .contact import mean_pressure_Pa
    from .segmented import FlaggedFeatures
    from .steady import wrap_phase

    grid = grid or PowerLawGrid()
    wanted = list(scene.features if names is None else names)
    pr = _protocol(scene)
    c = pr.setup
    table = c.feature_names()
    other = [k for k in wanted if k not in table or table[k][0] == "relax"]
    if other:
        raise RouteError(
            f"power-law steady route: features {other} are not served (it gives qs_force_N "
            "and the modulations' hf_amplitude/hf_phase)"
        )
    sh = _shape(scene, cell, c)
    ker = _scaled(kernel, sh.kernel_scale)
    n = cell.n_cells
    k = pr.spring_constant_N_per_m
    v = pr.velocity_m_per_s
    feats: dict[str, FloatArray] = {}
    flags, notes = {}, {}
    M = int(grid.approach_nodes)
    if "qs_force_N" in wanted:
        if not math.isfinite(c.qs_indentation_m):
            raise ValueError("qs_force_N needs the scene's [measured] qs_indentation_m")
        kinds = np.full(M + 1, NODE_INDENTATION)
        tg = c.qs_indentation_m * np.linspace(0.0, 1.0, M + 1)
        path = lee_radok_series_path(
            kinds, tg, ker, sh.prefactor, sh.exponent, v, k, sh.series_modulus
        )
        _check_path(path, "approach to qs_indentation_m")
        qs = path.force_N[:, -1]
        reached = qs < pr.setpoint_N
        feats["qs_force_N"] = np.where(reached, qs, np.nan)
        if (~reached).any():
            flags["qs_force_N"] = ~reached
            notes["qs_force_N"] = (
                f"{int((~reached).sum())} of {n} cells trigger before the indentation "
                f"qs_indentation_m = {c.qs_indentation_m:.4g} m; qs_force_N = NaN"
            )
    mods = [(j, f) for j, f in enumerate(c.frequencies_Hz)]
    need = [(j, f) for j, f in mods if any(nm in wanted for nm in _names(f))]
    two = _two_stage(scene, cell)
    if need or two.any() or extras is not None:
        Np = int(grid.pause_nodes) if pr.creep_s > 0 else 0
        kinds = np.r_[np.full(M + 1, NODE_FORCE), np.full(Np, NODE_HOLD)]
        tau = pr.creep_s * (np.arange(1, Np + 1) / max(Np, 1)) ** grid.pause_grading
        tg = np.r_[pr.setpoint_N * np.linspace(0.0, 1.0, M + 1), tau]
        path = lee_radok_series_path(
            kinds, tg, ker, sh.prefactor, sh.exponent, v, k, sh.series_modulus
        )
        _check_path(path, "approach to the trigger and the pause")
        d_tr = path.indentation_m[:, M]
        d0 = path.indentation_m[:, -1]
        omega = 2 * np.pi * np.asarray(c.frequencies_Hz, dtype=np.float64)
        Ev = np.asarray(complex_modulus(omega), dtype=complex).reshape(n, omega.size)
        if sh.law is None:  # column: Z = S E_cell*/L
            Ecell = series_complex_modulus_Pa(
                Ev, sh.K[:, None], sh.brush_length_m[:, None], sh.cell_length_m[:, None]
            )
            Z = sh.contact_area_m2 * Ecell / (sh.brush_length_m + sh.cell_length_m)[:, None]
        else:  # curved: Z = n c δ₀ⁿ⁻¹ K E_v*/(K + E_v*)
            Eser = series_complex_modulus_Pa(Ev, sh.K[:, None], 0.0, 1.0)
            Z = (sh.exponent * sh.prefactor * d0 ** (sh.exponent - 1.0))[:, None] * Eser
        H_A = np.asarray(c.H_A_re) + 1j * np.asarray(c.H_A_im)
        H_P = np.asarray(c.H_P_re) + 1j * np.asarray(c.H_P_im)
        A = np.asarray(c.amplitudes_m, dtype=np.float64)
        U = A[None, :] * (H_A[None, :] / (1 + H_P[None, :] * Z) - 1.0)
        if not np.isfinite(U).all():
            i = int(np.argmax(~np.isfinite(U).all(axis=1)))
            raise RouteError(
                f"power-law steady route: cell {i}: the modulation response is not finite"
            )
        for j, f in need:
            na, nph = _names(f)
            feats[na] = np.abs(U[:, j])
            feats[nph] = wrap_phase(np.angle(U[:, j]))
        if two.any():
            sc = _critical_stress(scene, cell)
            if sh.law is None:
                dF = np.abs(Z * (A[None, :] + U)).max(axis=1) if A.size else 0.0
                p = (pr.setpoint_N + dF) / sh.contact_area_m2
            else:
                p_tr = mean_pressure_Pa(sh.law, pr.setpoint_N, d_tr)
                dF = np.abs(k * U).max(axis=1) if A.size else 0.0
                p = np.maximum(p_tr, mean_pressure_Pa(sh.law, pr.setpoint_N + dF, d0))
            with np.errstate(invalid="ignore"):
                bad = two & (p >= sc)
            if bad.any():
                i = int(np.argmax(bad))
                raise RouteError(
                    f"power-law steady route: cell {i}'s stress {p[i]:.4g} Pa reaches its "
                    f"critical stress {sc[i]:.4g} Pa ({int(bad.sum())} such cells): the "
                    "route serves stage 1"
                )
        if extras is not None:
            extras["operating_indentation_m"] = d0
            extras["trigger_indentation_m"] = d_tr
            extras["impedance_N_per_m"] = Z
    missing = [k for k in wanted if k not in feats]
    if missing:
        raise ValueError(f"power-law steady route: cannot compute {missing} for this protocol")
    return FlaggedFeatures({k: feats[k] for k in wanted}, flags, notes)


def _names(f: float) -> tuple[str, str]:
    from ..scene import sweep_feature_names

    return sweep_feature_names(f)


def _two_stage(scene: Scene, cell: CellParams) -> NDArray[np.bool_]:
    return np.isfinite(_critical_stress(scene, cell))


def _critical_stress(scene: Scene, cell: CellParams) -> FloatArray:
    ops = cell.stage_operators(CellLaw.of(scene.cell))
    sc = np.asarray(ops.critical_stress_Pa)
    return sc[0] if sc.ndim > 1 else sc


def power_law_segmented_features(
    scene: Scene,
    cell: CellParams,
    *,
    grid: PowerLawGrid | None = None,
    names=None,
    extras: dict | None = None,
):
    """The scene's features of power-law cells on the segmented steady route (module
    docstring): :func:`kernel_segmented_features` with E_v(t) = E₀(t/t₀)^(−β) + μδ_D(t)
    and E_v* = E₀Γ(1−β)(iωt₀)^β + iωμ, the parameters per cell
    (:func:`power_law_cells`)."""
    E0, beta, mu = power_law_cells(scene, cell)
    kernel = RelaxationKernel.make(
        cell.n_cells,
        power_law_modulus_Pa=E0,
        power_law_exponent=beta,
        newtonian_viscosity_Pa_s=mu,
    )

    def modulus(omega):
        return complex_modulus_Pa(omega[None, :], E0[:, None], beta[:, None], mu[:, None])

    return kernel_segmented_features(
        scene, cell, kernel, modulus, grid=grid, names=names, extras=extras
    )
