"""Stability matrix: stiff and extreme cases, and what every solver route does with them.

Each :class:`Case` is one row: a scene (protocol, cantilever, solver) and a cell
pushed to an extreme. :func:`run_case` runs every route on it and returns, per
route, the features (or the error it raised) and the largest deviation from the
exact-LTI route (MODEL.md §5.2), which anchors the comparison:

* ``exact`` — DQM + matrix exponential (Eqs. 19–24), the anchor; must be finite.
* ``steady`` — steady-state fast path (features only); compared on the features
  it models (``qs_force_N``, ``hf_amplitude_m``, ``hf_phase_rad``). Its LF peak
  and peak interval leave out the beam's ring-down by design (see
  ``docs/accuracy.md``) and are only checked for finiteness. Outside its
  validity (a brush that changes stage during the record, a ring-down that is
  not short against the record; :mod:`brushmap.forward.validity`) it must
  refuse with a :class:`~brushmap.forward.system.RouteError` (exit 2 in the CLI).
* ``auto`` — steady where valid, exact elsewhere: the steady tolerances on the
  rows steady serves, exact's features to the last bit on the rows it refuses.
* ``reference-fixed`` — fixed-step Radau IIA (A-stable, order 5) as a matrix
  recursion, full record, all features.
* ``reference`` — adaptive Radau (``scipy``), on the first ``SHORT_RECORD_S`` of
  the record (the ring-down phase, its costliest), signal against signal; or a
  :class:`~brushmap.forward.system.RouteError` when its step estimate exceeds
  the bound.
* ``closed-form`` — quasi-static closed form (Eqs. 15–18 with the ramp) against
  the exact route's A = 0 run at t = T.

A row passes when every route is finite and within its stated tolerance of the
exact route, or raises the stated error type with the stated message. The tests
in ``tests/forward/test_stability.py`` parametrise over :data:`CASES`;
``python -m brushmap.studies.stability`` (or ``brushmap bench stability``)
writes the table of ``docs/stability.md``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from ..forward.cantilever import (
    beam_properties,
    clamped_free_roots,
    dqm_beam,
    dqm_beam_stable,
    natural_frequencies,
)
from ..forward.cell import CellLaw, CellParams, double_brush
from ..forward.exact import exact_lti
from ..forward.features import drives, scene_features, spectral_features
from ..forward.quasistatic import quasistatic_response
from ..forward.reference import reference, reference_steps_estimate
from ..forward.system import Drive, RouteError, Signals
from ..scene import CellDefaults, Scene, load_scene

__all__ = [
    "CASES",
    "Case",
    "SHORT_RECORD_S",
    "Tol",
    "case_by_name",
    "dqm_conditioning",
    "matrix_table",
    "run_case",
    "signal_features",
]

#: Routes of the matrix, in column order.
ROUTES = ("exact", "steady", "auto", "reference-fixed", "reference", "closed-form")

#: Record of the adaptive-reference check (its cost is the beam ring-down after t = 0).
SHORT_RECORD_S = 0.004

FEATURES = ("qs_force_N", "hf_amplitude_m", "hf_phase_rad", "lf_amplitude_m", "peak_interval_Hz")
#: Absolute floors of the comparisons: 1/1000 of the noise floors of MODEL.md §7.
FLOORS = {
    "qs_force_N": 1e-17,
    "hf_amplitude_m": 1.5e-15,
    "hf_phase_rad": 1e-6,
    "lf_amplitude_m": 1.5e-15,
    "peak_interval_Hz": 1e-9,
}


@dataclass(frozen=True)
class Tol:
    """Relative tolerances of one route against exact, per feature (None: finite only)."""

    qs_force_N: float | None = None
    hf_amplitude_m: float | None = None
    hf_phase_rad: float | None = None  # absolute, rad
    lf_amplitude_m: float | None = None
    peak_interval_Hz: float | None = None
    signal: float | None = None  # max |Δu| / max |u| (adaptive reference, short record)

    def items(self) -> list[tuple[str, float]]:
        return [(k, v) for k, v in self.__dict__.items() if v is not None]


#: Default tolerances (most rows); a row overrides what its physics changes.
STEADY_TOL = Tol(qs_force_N=1e-6, hf_amplitude_m=2e-3, hf_phase_rad=2e-3)
FIXED_TOL = Tol(
    qs_force_N=1e-6, hf_amplitude_m=1e-5, hf_phase_rad=1e-5, lf_amplitude_m=1e-3,
    peak_interval_Hz=0.0,
)  # fmt: skip
ADAPTIVE_TOL = Tol(signal=1e-3)
CLOSED_TOL = Tol(qs_force_N=1e-5)
#: Rows the steady route refuses: auto gives exact's features there, to the last bit.
AUTO_EXACT = Tol(
    qs_force_N=0.0, hf_amplitude_m=0.0, hf_phase_rad=0.0, lf_amplitude_m=0.0,
    peak_interval_Hz=0.0,
)  # fmt: skip


@dataclass(frozen=True)
class Case:
    """One row of the stability matrix.

    ``protocol``/``cantilever``/``solver`` override the force-clamp scene,
    ``law`` its ``[cell]`` law keys (``series_strain``,
    ``critical_brush_strain_tensile``), ``cell`` overrides the normal cervical
    cell (MODEL.md §7). ``tol`` maps a
    route to its :class:`Tol`, or to ``("raises", ErrorType, message fragment)``.
    """

    name: str
    what: str
    protocol: dict[str, Any] = field(default_factory=dict)
    cantilever: dict[str, Any] = field(default_factory=dict)
    solver: dict[str, Any] = field(default_factory=dict)
    cell: dict[str, Any] = field(default_factory=dict)
    tol: dict[str, Any] = field(default_factory=dict)
    slow: bool = False
    law: dict[str, Any] = field(default_factory=dict)

    def scene(self) -> Scene:
        sc = load_scene("force-clamp")
        sc = replace(sc, cell=replace(sc.cell, **self.law))
        return replace(
            sc.with_protocol(**self.protocol)
            .with_cantilever(**self.cantilever)
            .with_solver(**self.solver),
            name=f"stability-{self.name}",
        )

    def cell_params(self) -> CellParams:
        return CellParams.from_arrays(**(_default_cell() | self.cell))

    def tolerance(self, route: str) -> Any:
        base = {
            "steady": STEADY_TOL,
            "reference-fixed": FIXED_TOL,
            "reference": ADAPTIVE_TOL,
            "closed-form": CLOSED_TOL,
        }
        if route == "auto":
            # auto is the steady route where that is valid and exact's features where not
            return AUTO_EXACT if isinstance(self.tolerance("steady"), tuple) else STEADY_TOL
        return self.tol.get(route, base.get(route))


def _default_cell() -> dict[str, Any]:
    """The scene's default cell as :class:`CellParams` keywords (single stage)."""
    names = {f.name for f in fields(CellParams)} - {"brush_stiffness_stage2_N_per_m"}
    return {k: v for k, v in CellDefaults().__dict__.items() if k in names}


def _cancer() -> dict[str, Any]:
    d = double_brush(180e12, 2.6e-6, 640e12, 0.45e-6, 0.01)
    return {k: float(np.asarray(v).ravel()[0]) for k, v in d.items()}


def _dither_cell() -> dict[str, Any]:
    """A two-stage cell whose critical stress sits inside the dithered stress range.

    Protocol: step z₀ = 30 nm, v = 0, A = 10 nm at 100 Hz. The stage-1 stress
    relaxes slowly (β ≈ 0.1 s⁻¹) while the dithering swings it by ≈ ±40 % of its
    mean, so σ crosses σ_c twice per period for the whole record (≈ 1600 switches
    in 8 s). ε_c sets σ_c = λE_b1 ε_c to the record's mean quasi-static stress.
    """
    cell = CellParams.from_arrays(**_default_cell())
    bp = beam_properties(load_scene("force-clamp").cantilever)
    t = np.linspace(0.0, 8.0, 801)
    qs = quasistatic_response(cell, bp, t, step_m=DITHER_STEP_M)
    sigma_mean = float(np.mean(qs.force_N)) / bp.contact_area_m2
    eps_c = sigma_mean / float(cell.effective_brush_modulus_Pa[0])
    return {"brush_stiffness_stage2_N_per_m": 0.03, "critical_brush_strain": eps_c}


#: Step of the two-stage dithering row (v = 0).
DITHER_STEP_M = 30e-9

_REFUSE_STEPS = ("raises", RouteError, "use route='exact'")
#: The steady route's refusals (validity Decision, MODEL.md §5; brushmap.forward.validity).
_REFUSE_RINGDOWN = ("raises", RouteError, "rings down over 2Q/ω₁")
_REFUSE_STAGE = ("raises", RouteError, "changes stage")
#: Fixed-step Radau on switching cells (measured on two-stage-dither: 3e-7 HF, 7e-6 LF).
_FIXED_SWITCHING = Tol(qs_force_N=1e-6, hf_amplitude_m=1e-5, hf_phase_rad=1e-5, lf_amplitude_m=1e-3)
#: Fixed-step Radau on a long ring-down (measured on Q = 1e5: 5e-8 HF, 2e-5 LF).
_FIXED_RING = Tol(qs_force_N=1e-6, hf_amplitude_m=1e-4, hf_phase_rad=1e-4, lf_amplitude_m=1e-2)

CASES: tuple[Case, ...] = (
    Case("baseline", "normal cervical cell, default force-clamp record (8 s, 2 kHz)"),
    Case("cancer", "cancerous double brush (single stage reached)", cell=_cancer()),
    Case("kb-1e-6", "brush stiffness k_b = 1e-6 N/m", cell={"brush_stiffness_N_per_m": 1e-6}),
    Case("kb-1e2", "brush stiffness k_b = 1e2 N/m", cell={"brush_stiffness_N_per_m": 1e2}),
    Case("C-1e10", "brush density 1e10 m⁻²", cell={"brush_density_per_m2": 1e10}),
    Case("C-1e17", "brush density 1e17 m⁻²", cell={"brush_density_per_m2": 1e17}),
    Case("lb-1nm", "brush length 1 nm", cell={"brush_length_m": 1e-9}),
    Case("lb-5um", "brush length 5 µm", cell={"brush_length_m": 5e-6}),
    Case("no-brush", "no brush (SLS alone)", cell={"brush_density_per_m2": 0.0}),
    Case("alpha-1e-4", "α = 1e-4 s⁻¹ (cell barely relaxes)", cell={"alpha_per_s": 1e-4}),
    Case("alpha-1e4", "α = 1e4 s⁻¹ (cell relaxes in 0.1 ms)", cell={"alpha_per_s": 1e4}),
    Case("elastic", "e₁ → 0 (elastic cell, E₁, η₁ → ∞)", cell={"e1_Pa": 0.0}),
    Case("Q-0.5", "quality factor Q = 0.5 (overdamped beam)", cantilever={"quality_factor": 0.5}),
    Case(
        "Q-1e5",
        "quality factor Q = 1e5 (ring-down τ = 2Q/ω₁ ≈ 5 s)",
        cantilever={"quality_factor": 1e5},
        tol={
            # the steady route has no ring-down: before its refusal its HF peak was 47 %
            # and 2.9 rad off; the reference needs far too many steps
            "steady": _REFUSE_RINGDOWN,
            "reference": _REFUSE_STEPS,
            "reference-fixed": _FIXED_RING,
        },
    ),
    Case(
        "Q-1e3",
        "quality factor Q = 1e3 (τ = 2Q/ω₁ = 54 ms, 6.7e-3 of the record)",
        cantilever={"quality_factor": 1e3},
        tol={"steady": _REFUSE_RINGDOWN, "reference": _REFUSE_STEPS},
    ),
    Case(
        "Q-1e6",
        "quality factor Q = 1e6 (τ = 54 s, longer than the record)",
        cantilever={"quality_factor": 1e6},
        tol={
            "steady": _REFUSE_RINGDOWN,
            "reference": _REFUSE_STEPS,
            "reference-fixed": _FIXED_RING,
        },
    ),
    Case(
        "gamma-0",
        "no background dissipation, γ = 0 (the beam never rings down)",
        cantilever={"damping_N_s_per_m2": 0.0},
        tol={
            "steady": _REFUSE_RINGDOWN,
            "reference": _REFUSE_STEPS,
            "reference-fixed": _FIXED_RING,
        },
    ),
    Case("N-5", "DQM N = 5 (1 mode)", solver={"dqm_points": 5}),
    Case(
        "N-41",
        "DQM N = 41 (cond(K) ≈ 1e10; 8 spurious eigenvalues held static)",
        solver={"dqm_points": 41},
        tol={"reference": _REFUSE_STEPS},
    ),
    Case(
        "f-1Hz",
        "dithering f = 1 Hz (8 periods)",
        protocol={"dither_frequency_Hz": (1.0,)},
        tol={"steady": Tol(qs_force_N=1e-6, hf_amplitude_m=2e-3, hf_phase_rad=2e-3)},
    ),
    Case(
        "f-nyquist",
        "f = 999.875 Hz, just under Nyquist (f_s = 2 kHz, band 1 kHz)",
        protocol={"dither_frequency_Hz": (999.875,), "band_Hz": 1000.0},
    ),
    Case(
        "T-0.1s",
        "record 0.1 s (10 periods)",
        protocol={"record_s": 0.1},
        tol={
            # τ/T = 1.1e-2: the ring-down leaks 2 % (1 sd) into the HF bin; steady refuses
            "steady": _REFUSE_RINGDOWN,
            "reference-fixed": Tol(
                qs_force_N=1e-6, hf_amplitude_m=1e-4, hf_phase_rad=1e-3, lf_amplitude_m=1e-2
            ),
        },
    ),
    Case(
        "T-600s",
        "record 600 s (1.2 M samples)",
        protocol={"record_s": 600.0},
        tol={"reference": ("raises", RouteError, "use route='exact'")},
        slow=False,
    ),
    Case("v-0", "no ramp, v = 0", protocol={"velocity_m_per_s": 0.0}),
    Case(
        "A-0",
        "no dithering, A = 0 (the dynamic and quasi-static runs coincide)",
        protocol={"dither_amplitude_m": 0.0},
    ),
    Case(
        "two-stage-dither",
        "two-stage brush, σ dithers across σ_c for the whole record (≈ 1600 switches)",
        protocol={"velocity_m_per_s": 0.0, "step_m": DITHER_STEP_M},
        cell=_dither_cell(),
        tol={
            # the stress dithers across σ_c: the steady route refuses this cell
            "steady": _REFUSE_STAGE,
            "reference-fixed": Tol(
                qs_force_N=1e-6, hf_amplitude_m=1e-5, hf_phase_rad=1e-5, lf_amplitude_m=1e-3
            ),
            "reference": Tol(signal=1e-3),
        },
    ),
)


CASES += (
    Case(
        "stage-change",
        "two-stage brush (k_b2 = 3k_b, ε_c = 0.0038) whose ramp crosses σ_c during the record",
        cell={"brush_stiffness_stage2_N_per_m": 0.03, "critical_brush_strain": 0.0038},
        tol={
            # before the refusal: HF amplitude +13 %, phase 0.02 rad off (review, issue 14)
            "steady": _REFUSE_STAGE,
            "reference-fixed": _FIXED_SWITCHING,
        },
    ),
    Case(
        "tensile-ramp",
        "pulling at v = −25 nm/s: the stress goes into tension and crosses −σ_ct "
        "(symmetric law, ε_c = 0.003)",
        protocol={"velocity_m_per_s": -25e-9},
        cell={"brush_stiffness_stage2_N_per_m": 0.03, "critical_brush_strain": 0.003},
        tol={"steady": _REFUSE_STAGE, "reference-fixed": _FIXED_SWITCHING},
    ),
    Case(
        "tensile-held",
        "step z₀ = −100 nm, v = 0: held in the tensile stage 2 for the whole record",
        protocol={"velocity_m_per_s": 0.0, "step_m": -100e-9},
        cell={"brush_stiffness_stage2_N_per_m": 0.03, "critical_brush_strain": 0.001},
    ),
    Case(
        "consistent",
        "series_strain = consistent (Eq. 5 carried through), two-stage ramp (ε_c = 0.0038)",
        law={"series_strain": "consistent"},
        cell={"brush_stiffness_stage2_N_per_m": 0.03, "critical_brush_strain": 0.0038},
        tol={"steady": _REFUSE_STAGE, "reference-fixed": _FIXED_SWITCHING},
    ),
    Case(
        "consistent-lb-1nm",
        "series_strain = consistent with a 1 nm brush (K_s = λ C k_b l_v, r → 1)",
        law={"series_strain": "consistent"},
        cell={"brush_length_m": 1e-9},
    ),
)


def case_by_name(name: str) -> Case:
    for c in CASES:
        if c.name == name:
            return c
    raise KeyError(name)


# --------------------------------------------------------------------------- running
def signal_features(scene: Scene, sig: Signals) -> dict[str, np.ndarray]:
    """Features of MODEL.md §6 from a force-clamp :class:`Signals` (one drive)."""
    p = scene.protocol
    du = sig.u_dynamic_m - sig.u_quasistatic_m
    out = spectral_features(du, p.sample_rate_Hz, p.dither_frequency_Hz[0], p.band_Hz)
    out["qs_force_N"] = sig.final_force_quasistatic_N
    return out


def _rel(a: float, b: float, name: str) -> float:
    if name == "hf_phase_rad":
        return float(abs((a - b + math.pi) % (2 * math.pi) - math.pi))
    if name == "peak_interval_Hz":
        return float(abs(a - b))
    return float(abs(a - b) / max(abs(b), FLOORS[name] * 1e3))


@dataclass
class RouteResult:
    route: str
    ok: bool
    detail: str
    wall_s: float
    deviations: dict[str, float] = field(default_factory=dict)
    features: dict[str, float] = field(default_factory=dict)
    error: str | None = None


def _check(case: Case, route: str, feats: dict, anchor: dict, wall: float) -> RouteResult:
    tol = case.tolerance(route)
    vals = {k: float(np.asarray(v).ravel()[0]) for k, v in feats.items()}
    finite = all(math.isfinite(v) for v in vals.values())
    if isinstance(tol, tuple):
        return RouteResult(route, False, f"expected {tol[1].__name__}, got values", wall, {}, vals)
    devs = {k: _rel(vals[k], anchor[k], k) for k, _ in tol.items() if k in vals}
    bad = [k for k, t in tol.items() if k in devs and not devs[k] <= t]
    ok = finite and not bad
    detail = ", ".join(f"{k} {devs[k]:.1e} ≤ {t:g}" for k, t in tol.items() if k in devs)
    if not finite:
        detail = "non-finite: " + ", ".join(k for k, v in vals.items() if not math.isfinite(v))
    elif bad:
        detail = "exceeds: " + ", ".join(f"{k} {devs[k]:.2e} > {tol.__dict__[k]:g}" for k in bad)
    return RouteResult(route, ok, detail or "finite", wall, devs, vals)


def _expect_error(case: Case, route: str, exc: BaseException, wall: float) -> RouteResult:
    tol = case.tolerance(route)
    msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    if isinstance(tol, tuple) and isinstance(exc, tol[1]) and tol[2] in str(exc):
        return RouteResult(route, True, f"{type(exc).__name__}: {msg}", wall, error=msg)
    return RouteResult(route, False, f"unexpected {type(exc).__name__}: {msg}", wall, error=msg)


def run_case(case: Case, routes: tuple[str, ...] | None = None) -> dict[str, RouteResult]:
    """Run every route on ``case`` and check it against the exact route (see module doc)."""
    routes = routes or ROUTES
    scene = case.scene()
    cell = case.cell_params()
    p = scene.protocol
    N = scene.solver.dqm_points
    dr = drives(p)[0]
    res: dict[str, RouteResult] = {}
    t0 = time.perf_counter()
    law = CellLaw.of(scene.cell)
    sig = exact_lti(cell, scene.cantilever, dr, dqm_points=N, law=law)
    wall = time.perf_counter() - t0
    anchor_f = signal_features(scene, sig)
    anchor = {k: float(v[0]) for k, v in anchor_f.items()}
    finite = all(math.isfinite(v) for v in anchor.values()) and bool(
        np.isfinite(sig.u_dynamic_m).all()
    )
    res["exact"] = RouteResult(
        "exact",
        finite,
        f"finite, {int(sig.n_switches[0])} stage switches" if finite else "non-finite",
        wall,
        {},
        anchor,
    )
    for route in routes:
        if route == "exact":
            continue
        t0 = time.perf_counter()
        try:
            if route in ("steady", "auto"):
                feats = scene_features(scene, cell, route)
            elif route == "reference-fixed":
                s = reference(cell, scene.cantilever, dr, dqm_points=N, method="fixed", law=law)
                feats = signal_features(scene, s)
            elif route == "closed-form":
                bp = beam_properties(scene.cantilever)
                qs = quasistatic_response(
                    cell, bp, np.array([p.record_s]), step_m=p.step_m,
                    velocity_m_per_s=p.velocity_m_per_s, law=law,
                )  # fmt: skip
                feats = {"qs_force_N": qs.final_force_N}
            elif route == "reference":
                feats = _adaptive_short(case, scene, cell, dr, N)
            else:
                raise ValueError(route)
        except (RouteError, ValueError) as e:
            res[route] = _expect_error(case, route, e, time.perf_counter() - t0)
            continue
        wall = time.perf_counter() - t0
        if route == "reference" and "signal" in feats:
            tol = case.tolerance(route)
            dev = feats["signal"]
            if isinstance(tol, tuple):
                res[route] = RouteResult(route, False, f"expected {tol[1].__name__}", wall)
            else:
                ok = math.isfinite(dev) and dev <= tol.signal
                res[route] = RouteResult(
                    route, ok, f"signal {dev:.1e} ≤ {tol.signal:g} (first {SHORT_RECORD_S} s)",
                    wall, {"signal": dev},
                )  # fmt: skip
            continue
        res[route] = _check(case, route, feats, anchor, wall)
    return res


def _adaptive_short(case: Case, scene: Scene, cell: CellParams, dr: Drive, N: int) -> dict:
    """Adaptive Radau against exact on the first SHORT_RECORD_S (or its refusal)."""
    s = scene.solver
    law = CellLaw.of(scene.cell)
    # the full record is what a user would ask for: refuse it first if it is beyond the bound
    short = replace(dr, record_s=SHORT_RECORD_S)
    est_full = reference_steps_estimate(dr, scene.cantilever, N, 1e-6, s.atol_m)
    if est_full > s.max_steps:
        # what a user asking for this record gets: the RouteError (the estimate is checked
        # inside reference())
        reference(cell, scene.cantilever, dr, dqm_points=N, rtol=1e-6, atol_m=s.atol_m, law=law)
    ex = exact_lti(cell, scene.cantilever, short, dqm_points=N, quasistatic=False, law=law)
    ref = reference(
        cell, scene.cantilever, short, dqm_points=N, rtol=1e-6, atol_m=s.atol_m,
        max_steps=200_000, quasistatic=False, law=law,
    )  # fmt: skip
    scale = max(float(np.max(np.abs(ex.u_dynamic_m))), 1e-18)
    return {"signal": float(np.max(np.abs(ref.u_dynamic_m - ex.u_dynamic_m)) / scale)}


# --------------------------------------------------------------------------- conditioning
def dqm_conditioning(points: tuple[int, ...] = (5, 7, 9, 13, 21, 31, 41, 51)) -> list[dict]:
    """Condition numbers of the DQM systems and the natural-frequency error (Eqs. 19–21)."""
    from ..scene import Cantilever

    rows = []
    ref = clamped_free_roots(4) ** 2
    for n in points:
        raw, st = dqm_beam(n), dqm_beam_stable(n)
        k = min(4, st.n_dof)
        nf = natural_frequencies(Cantilever(), k, n)
        err = float(np.max(np.abs(nf["beta_l"] ** 2 / ref[:k] - 1)))
        rows.append(
            {
                "N": n,
                "cond_boundary": raw.cond_boundary,
                "cond_K": raw.cond_K,
                "cond_K_stable": st.cond_K,
                "spurious_held_static": st.n_static,
                "modes_compared": k,
                "max_rel_error_f": err,
            }
        )
    return rows


def matrix_table(results: dict[str, dict[str, RouteResult]]) -> str:
    """Markdown table: row → what each route does."""
    routes = ROUTES
    head = "| case | what | " + " | ".join(routes) + " |"
    sep = "|" + "---|" * (len(routes) + 2)
    lines = [head, sep]
    for case in CASES:
        if case.name not in results:
            continue
        r = results[case.name]
        cells = []
        for rt in routes:
            x = r.get(rt)
            if x is None:
                cells.append("—")
                continue
            mark = "✓" if x.ok else "✗"
            cells.append(f"{mark} {x.detail} ({x.wall_s:.2g} s)".replace("|", "/"))
        lines.append(f"| {case.name} | {case.what} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:  # pragma: no cover - report helper
    import sys

    results = {}
    for c in CASES:
        t0 = time.perf_counter()
        results[c.name] = run_case(c)
        print(f"{c.name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
        for r in results[c.name].values():
            print(f"   {r.route}: {'ok' if r.ok else 'FAIL'} {r.detail}", file=sys.stderr)
    print(matrix_table(results))
    print()
    import pandas as pd

    df = pd.DataFrame(dqm_conditioning())
    print("| " + " | ".join(df.columns) + " |")
    print("|" + "---|" * len(df.columns))
    for row in df.itertuples(index=False):
        print("| " + " | ".join(f"{v:.3g}" if isinstance(v, float) else str(v) for v in row) + " |")


if __name__ == "__main__":  # pragma: no cover
    main()
