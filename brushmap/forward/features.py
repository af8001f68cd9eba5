"""Features of MODEL.md §6, from signals and from the steady-state route.

Spectrum convention: for n samples at t_k = k/f_s the single-sided amplitude
spectrum of the difference signal Δu = u_dynamic − u_quasi-static is
|X_k|·2/n for k ≥ 1 and |X_0|/n at 0 Hz, X = FFT(Δu) (rectangular window,
whole number of dithering periods), restricted to the band.

* ``hf_amplitude_m`` — the largest spectral value in [f/2, band];
  ``hf_phase_rad`` — φ ∈ (−π, π] such that that component is a·sin(2πf_k t + φ),
  i.e. φ = arg X_k + π/2.
* ``lf_amplitude_m`` — the largest local maximum in [0, f/2) (a bin above its
  lower neighbour and not below its upper one; the 0 Hz bin is a peak when it
  exceeds bin 1). If the range has no local maximum, its largest value.
* ``peak_interval_Hz`` — frequency of the HF peak minus that of the LF peak.
* ``qs_force_N`` — interaction force of the quasi-static run at t = T.

Routes (MODEL.md §5): ``steady`` (closed forms, no time series; refuses the cells
outside its validity, :mod:`brushmap.forward.validity`), ``exact``, ``reference``
and ``auto`` — steady for the cells where it is valid, exact for the others, per
cell (:func:`plan_routes`, :func:`route_chunks`; the split is returned in a
:class:`RoutePlan`). **Decision:** ``auto`` is the default (``Solver.route``);
the built-in scenes name no route, so they use it, and every population, map
and feature table is computed by it unless a command says otherwise.

Contact shapes (MODEL.md §10). A curved tip (``[contact] shape`` sphere, cone or
pyramid) is served by the steady route of :mod:`brushmap.forward.contact_steady`
where :func:`~brushmap.forward.validity.contact_steady_validity` holds, and by the
reference route (the nonlinear contact in full) elsewhere: ``auto`` sends the cells
that steady refuses to reference, not exact. **Decision:** the exact LTI route is
linear and is not shown equal to the reference under a curved tip, so ``--route
exact`` on such a scene is a :class:`RouteError` naming the shape and the route.
Quasi-static-only scenes of a curved tip (relaxation, ``qs_force_N`` alone) take
the Lee–Radok path solver :func:`brushmap.forward.lee_radok.lee_radok_path`.

Intracellular power law (MODEL.md §12, ``[cell] intracellular = "power_law"``): the
steady route of a measured (segmented) protocol serves it
(:mod:`brushmap.forward.power_law_segmented`, Lee–Radok quadrature), and ``auto`` takes
it; every other route and protocol raises a one-line :class:`RouteError` naming the law
and the route (:func:`_power_law_route`), before any work.

Steady-state route (features only, no time series): Δu over the record is the
steady sinusoid Im(U e^{iωt}) plus the slow transient c e^{s_p t}; both have
closed-form DFTs (:mod:`brushmap.forward.steady`, written once for NumPy and
PyTensor). What the steady route leaves out is the beam's own ring-down
(τ = 2Q/ω₁ ≈ 1 ms) and the beam inertia in the slow transient (O(s_p²/ω₁²));
the difference from exact LTI + FFT is measured in the tests and in
``brushmap bench accuracy``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..scene import Protocol, Scene, protocol_features, sweep_feature_names
from .cantilever import beam_properties
from .cell import CellLaw, CellParams, tip_stage_operators
from .contact import ContactLaw, contact_law
from .contact_steady import contact_steady_features, contact_steady_setup
from .exact import exact_lti
from .quasistatic import quasistatic_response, relaxation_closed_form
from .reference import reference
from .steady import harmonic_response, steady_setup
from .steady import steady_features as _steady_features
from .steady import wrap_phase as _wrap_phase
from .system import Drive, RouteError, Signals
from .validity import (
    SteadyValidity,
    contact_steady_validity,
    dither_stress_amplitude_Pa,
    steady_validity,
)

FloatArray = NDArray[np.float64]

__all__ = [
    "CHUNK_SIZE",
    "ROUTES",
    "exact_lenient",
    "RoutePlan",
    "plan_routes",
    "resolve_route",
    "route_chunks",
    "scene_features_routed",
    "amplitude_spectrum",
    "drives",
    "scene_features",
    "scene_signals",
    "spectral_features",
    "wrap_phase",
]

#: Solver routes of the dynamic features (MODEL.md §5); ``auto`` is steady where valid.
ROUTES = ("auto", "steady", "exact", "reference")

#: Cells per call of the feature computation, per route (memory bound of each route:
#: exact holds (cells, 2, 2, n_samples) floats, ≈ 0.5 MB per cell on the default record).
CHUNK_SIZE = {"steady": 100_000, "exact": 256, "reference": 1, "closed-form": 100_000}


def wrap_phase(phi: FloatArray) -> FloatArray:
    """Wrap to (−π, π] (:func:`brushmap.forward.steady.wrap_phase`)."""
    return _wrap_phase(phi)


def amplitude_spectrum(
    du: FloatArray, sample_rate_Hz: float, band_Hz: float
) -> tuple[FloatArray, NDArray[np.complex128], FloatArray]:
    """Single-sided amplitude spectrum of the last axis, restricted to [0, band].

    Returns ``(freq_Hz, X, amplitude)`` where X is the raw DFT and amplitude the
    single-sided amplitude of MODEL.md §6.
    """
    n = du.shape[-1]
    X = np.fft.rfft(du, axis=-1)
    f = np.fft.rfftfreq(n, 1.0 / sample_rate_Hz)
    keep = f <= band_Hz + 1e-9 * sample_rate_Hz
    X, f = X[..., keep], f[keep]
    amp = np.abs(X) * (2.0 / n)
    amp[..., 0] /= 2.0
    if n % 2 == 0 and f[-1] == sample_rate_Hz / 2:
        amp[..., -1] /= 2.0
    return f, X, amp


def _pick_peaks(
    f: FloatArray, X: NDArray[np.complex128], amp: FloatArray, f_dither: float, band_Hz: float
) -> dict[str, FloatArray]:
    hf_sel = (f >= f_dither / 2) & (f <= band_Hz + 1e-12)
    lf_sel = f < f_dither / 2
    hf_idx = np.nonzero(hf_sel)[0]
    k_hf = hf_idx[np.argmax(amp[..., hf_idx], axis=-1)]
    rows = np.arange(amp.shape[0])
    hf_amp = amp[rows, k_hf]
    hf_phase = wrap_phase(np.angle(X[rows, k_hf]) + np.pi / 2)
    lf_idx = np.nonzero(lf_sel)[0]
    a = amp[..., lf_idx]
    prev = np.concatenate([np.full(a.shape[:-1] + (1,), -np.inf), a[..., :-1]], axis=-1)
    nxt_full = amp[..., lf_idx[-1] + 1 : lf_idx[-1] + 2]
    nxt = np.concatenate([a[..., 1:], nxt_full], axis=-1)
    is_peak = (a > prev) & (a >= nxt)
    is_peak[..., 0] = a[..., 0] > a[..., 1] if a.shape[-1] > 1 else True
    cand = np.where(is_peak, a, -np.inf)
    none = ~np.isfinite(cand).any(axis=-1)
    cand = np.where(none[:, None], a, cand)
    j = np.argmax(cand, axis=-1)
    k_lf = lf_idx[j]
    return {
        "hf_amplitude_m": hf_amp,
        "hf_phase_rad": hf_phase,
        "lf_amplitude_m": amp[rows, k_lf],
        "peak_interval_Hz": f[k_hf] - f[k_lf],
    }


def spectral_features(
    du: FloatArray, sample_rate_Hz: float, f_dither_Hz: float, band_Hz: float
) -> dict[str, FloatArray]:
    """HF/LF peaks, phase and interval of the difference signal ``du`` (n_cells, n)."""
    du = np.atleast_2d(du)
    f, X, amp = amplitude_spectrum(du, sample_rate_Hz, band_Hz)
    return _pick_peaks(f, X, amp, f_dither_Hz, band_Hz)


def drives(p: Protocol) -> list[Drive]:
    """One :class:`Drive` per dithering frequency of the protocol."""
    if not p.dynamic:
        return [Drive(p.step_m, p.velocity_m_per_s, 0.0, 0.0, p.record_s, p.sample_rate_Hz)]
    return [
        Drive(p.step_m, p.velocity_m_per_s, p.dither_amplitude_m, f, p.record_s, p.sample_rate_Hz)
        for f in p.dither_frequency_Hz
    ]


def _assemble(p: Protocol, qs_force: FloatArray, spectral: list[dict]) -> dict[str, FloatArray]:
    feats: dict[str, FloatArray] = {"qs_force_N": qs_force}
    if p.kind == "force-clamp":
        feats.update(spectral[0])
    else:
        for f, sf in zip(p.dither_frequency_Hz, spectral, strict=True):
            na, nph = sweep_feature_names(f)
            feats[na] = sf["hf_amplitude_m"]
            feats[nph] = sf["hf_phase_rad"]
    return feats


# --------------------------------------------------------------------------- routes
@dataclass(frozen=True)
class RoutePlan:
    """Which route serves each cell (``route``), and why the steady route refused where
    it did (``reason``, "" elsewhere). ``requested`` is the route asked for."""

    requested: str
    route: NDArray[np.object_]
    reason: NDArray[np.object_]

    def split(self) -> dict[str, int]:
        """Number of cells per route, e.g. ``{"steady": 998, "exact": 2}``."""
        names, counts = np.unique(self.route.astype(str), return_counts=True)
        return {str(k): int(v) for k, v in zip(names, counts, strict=True)}

    def summary(self) -> str:
        """One line: the split and, where steady refused, the reasons' counts."""
        parts = [f"{n} {r}" for r, n in sorted(self.split().items(), key=lambda kv: -kv[1])]
        line = f"route {self.requested}: " + ", ".join(parts) + " (cells)"
        refused = self.reason[self.reason != ""]
        if refused.size:
            kinds = {}
            for r in refused:
                key = (
                    "ring-down"
                    if "rings down" in r
                    else "near contact"
                    if "operating indentation" in r
                    else "stage change"
                )
                kinds[key] = kinds.get(key, 0) + 1
            why = ", ".join(f"{v} {k}" for k, v in kinds.items())
            line += f"; steady refused {refused.size}: {why}"
        return line


def resolve_route(scene: Scene, route: str | None) -> str:
    """``route`` or the scene's ``solver.route``, checked against :data:`ROUTES`."""
    route = route or scene.solver.route
    if route not in ROUTES:
        raise ValueError(f"route = {route!r}; expected one of {', '.join(ROUTES)}")
    return route


def _closed_form_only(scene: Scene) -> bool:
    """Relaxation scenes and dynamic scenes whose channels are quasi-static only."""
    p = scene.protocol
    return p.kind == "relaxation" or not any(k != "qs_force_N" for k in scene.features)


def _steady_route(scene: Scene, cell: CellParams) -> tuple[dict[str, FloatArray], SteadyValidity]:
    """Steady-route features of every cell and where they are valid (one vectorised pass).

    The features use the operators of the stage each cell starts the record in
    (the one it stays in wherever the route is valid); ``qs_force_N`` is the
    closed form. See :mod:`brushmap.forward.validity`.
    """
    law = curved_contact(scene)
    if law is not None:
        return _contact_steady_route(scene, cell, law)
    p = scene.protocol
    bp = beam_properties(scene.cantilever)
    ops = cell.stage_operators(CellLaw.of(scene.cell))
    qs = quasistatic_response(
        cell,
        bp,
        np.array([p.record_s]),
        step_m=p.step_m,
        velocity_m_per_s=p.velocity_m_per_s,
        ops=ops,
    )
    stage = qs.initial_stage_index
    p1, q0, q1, _ = ops.select(stage)
    L = ops.total_length_m
    c = steady_setup(scene)
    extras: dict = {}
    feats = _steady_features(
        p1, q0, q1, L, c, qs_force=qs.final_force_N, names=list(scene.features), extras=extras
    )
    sd = []
    if p.dither_amplitude_m > 0:
        for j, f in enumerate(c.frequencies_Hz):
            U = extras["U"].get(j)
            if U is None:  # a frequency without a wanted channel still dithers the cell
                U, _, _ = harmonic_response(p1, q0, q1, L, c, j)
            sd.append(dither_stress_amplitude_Pa(p1, q0, q1, L, 2 * np.pi * f, c.amplitude_m, U))
    return feats, steady_validity(ops, qs, sd, bp, p.record_s)


def curved_contact(scene: Scene) -> ContactLaw | None:
    """The scene's tip law if it is curved (sphere, cone, pyramid), None for the column."""
    if scene.contact.shape == "column":
        return None
    return contact_law(scene.contact)


def fallback_route(scene: Scene) -> str:
    """The route ``auto`` takes where steady refuses: exact (column) or reference (curved)."""
    return "exact" if curved_contact(scene) is None else "reference"


def _refuse_exact(scene: Scene) -> None:
    """The exact LTI route serves the column only (module docstring, Decision)."""
    law = curved_contact(scene)
    if law is not None:
        raise RouteError(
            f"exact route: the {law.shape} contact is nonlinear (F ∝ δ^{law.exponent:g}) and "
            "the exact LTI route serves only the column contact; use route='steady', "
            "route='reference' or route='auto'"
        )


def _contact_steady_route(
    scene: Scene, cell: CellParams, law: ContactLaw
) -> tuple[dict[str, FloatArray], SteadyValidity]:
    """Steady-route features of a curved tip (:mod:`brushmap.forward.contact_steady`) with
    stage 1's operators, and where they are valid (the stage by the mean contact pressure,
    the linearisation near contact, the ring-down)."""
    p = scene.protocol
    bp = beam_properties(scene.cantilever)
    ops = tip_stage_operators(cell, CellLaw.of(scene.cell), curved=True)
    p1, q0, q1, _ = ops.select(np.zeros(cell.n_cells, dtype=np.int64))
    c = steady_setup(scene)
    extras: dict = {}
    feats = contact_steady_features(
        p1, q0, q1, c, contact_steady_setup(law), names=list(scene.features), extras=extras
    )
    val = contact_steady_validity(
        ops, law.shape, law.area_coeff, law.area_exponent, extras, bp, p.record_s,
        p.dither_amplitude_m > 0,
    )  # fmt: skip
    return feats, val


def _contact_quasistatic(scene: Scene, cell: CellParams) -> dict[str, FloatArray]:
    """Quasi-static features of a curved tip (relaxation, or ``qs_force_N`` alone) by the
    Lee–Radok path solver (:func:`brushmap.forward.lee_radok.lee_radok_path`): a step z₀
    at t = 0, then the ramp v (or a constant height) over the record, the lever in series.

    ``relax_force_initial_N`` is F(0⁺) (the glassy law), ``qs_force_N`` F(T).
    **Decision (relaxation under a curved tip):** the relaxation is not one exponential,
    so ``relax_force_final_N`` is the relaxed equilibrium k(z₀ − δ∞) = c q₀ δ∞ⁿ −
    A(δ∞) q₀ ε_s of the stage the cell ends the record in, and ``relax_rate_per_s`` the
    rate of the law linearised there, β = (1 + C q₀ K)/(p₁ + C q₁ K) with
    K = d/dδ [c δⁿ − A(δ) ε_s] at δ∞ and C = 1/k: the rate an exponential fit to the
    tail finds. For the column both are Eqs. 17–18.
    """
    from .lee_radok import PathPiece, lee_radok_path

    p = scene.protocol
    law = contact_law(scene.contact)
    bp = beam_properties(scene.cantilever)
    ops = tip_stage_operators(cell, CellLaw.of(scene.cell), curved=not law.is_column)
    C = 1.0 / bp.spring_constant_N_per_m
    T = float(p.record_s)
    pieces = [PathPiece("step", step_m=float(p.step_m), samples_s=(0.0,))]
    if p.velocity_m_per_s:
        pieces.append(PathPiece("ramp", T, float(p.velocity_m_per_s), samples_s=(T,)))
    else:
        pieces.append(PathPiece("hold_height", T, samples_s=(T,)))
    path = lee_radok_path(law, ops, C, pieces)
    feats = {"qs_force_N": path.pieces[-1].end_force_N}
    if p.kind == "relaxation":
        st = path.pieces[-1].end_stage_index
        p1, q0, q1, es = ops.select(st)
        z0, k, cc, n = float(p.step_m), 1.0 / C, law.prefactor, law.exponent

        def phi(d):
            return k * (z0 - d) - cc * q0 * d**n + law.area_coeff * d**law.area_exponent * q0 * es

        lo, hi = np.zeros(cell.n_cells), np.full(cell.n_cells, z0)
        for _ in range(100):  # bisection: φ(0) = k z₀ > 0 ≥ φ(z₀) for a loaded contact
            mid = 0.5 * (lo + hi)
            pos = phi(mid) > 0
            lo, hi = np.where(pos, mid, lo), np.where(pos, hi, mid)
        d_inf = 0.5 * (lo + hi)
        K = n * cc * d_inf ** (n - 1.0) - (
            law.area_exponent * law.area_coeff * d_inf ** (law.area_exponent - 1.0) * es
        )
        feats["relax_force_initial_N"] = path.pieces[0].end_force_N
        feats["relax_force_final_N"] = k * (z0 - d_inf)
        feats["relax_rate_per_s"] = (1.0 + C * q0 * K) / (p1 + C * q1 * K)
    return {nm: feats[nm] for nm in scene.features}


def _refusal(
    validity: SteadyValidity, names: ArrayLike | None, fallback: str = "exact"
) -> RouteError:
    i = validity.first_refused()
    who = f"cell {np.asarray(names, dtype=object)[i]!r}" if names is not None else f"cell {i}"
    n, k = validity.ok.size, validity.n_refused
    return RouteError(
        f"steady route: {who}: {validity.reason[i]}; {k} of {n} cells refused; use "
        f"route='auto' (steady where valid, {fallback} elsewhere) or route='{fallback}'"
    )


def plan_routes(
    scene: Scene, cell: CellParams, route: str | None = None, names: ArrayLike | None = None
) -> RoutePlan:
    """Which route serves each cell for ``route`` (default: the scene's).

    ``steady`` raises a :class:`RouteError` naming the first refused cell
    (``names[i]``, default its index), the reason and the count; ``auto``
    takes steady where it is valid and exact elsewhere; the closed forms serve
    relaxation scenes and quasi-static channels on every route.
    """
    route = resolve_route(scene, route)
    n = cell.n_cells
    none = np.full(n, "", dtype=object)
    if scene.cell.power_law:
        _power_law_route(scene, route)
        return RoutePlan(route, np.full(n, "steady", dtype=object), none)
    if scene.protocol.kind == "segmented":
        if route in ("exact", "reference"):
            return RoutePlan(route, np.full(n, route, dtype=object), none)
        from .segmented import stage_change_after_modulation

        val = _segmented_validity(scene, cell)
        if route == "steady" and val.n_refused:
            raise _refusal(val, names)
        served = np.where(val.ok, "steady", "exact").astype(object)
        # neither route represents a stage change during the modulations: no features
        lost = ~val.ok & stage_change_after_modulation(scene, cell)
        served[lost] = "none"
        return RoutePlan(route, served, val.reason)
    if _closed_form_only(scene):
        return RoutePlan(route, np.full(n, "closed-form", dtype=object), none)
    if route == "exact":
        _refuse_exact(scene)
    if route in ("exact", "reference"):
        return RoutePlan(route, np.full(n, route, dtype=object), none)
    _, val = _steady_route(scene, cell)
    fb = fallback_route(scene)
    if route == "steady" and val.n_refused:
        raise _refusal(val, names, fb)
    return RoutePlan(route, np.where(val.ok, "steady", fb).astype(object), val.reason)


def route_chunks(plan: RoutePlan, chunk_size: int | None = None) -> list[tuple[str, NDArray]]:
    """Chunks ``(route, cell indices)`` of a plan: the cells of one route together, at most
    ``chunk_size`` (default :data:`CHUNK_SIZE` of the route) per chunk, in cell order.

    ``route`` is what :func:`scene_features` takes for the chunk (closed-form cells keep
    the requested route: every route gives them the closed form)."""
    out = []
    for r in dict.fromkeys(plan.route.tolist()):
        if r == "none":  # cells no route serves (their features stay NaN, flagged)
            continue
        idx = np.nonzero(plan.route == r)[0]
        size = chunk_size or CHUNK_SIZE[r]
        arg = plan.requested if r == "closed-form" else r
        out += [(arg, idx[i : i + size]) for i in range(0, idx.size, size)]
    return out


def scene_features_routed(
    scene: Scene, cell: CellParams, route: str | None = None
) -> tuple[dict[str, FloatArray], RoutePlan]:
    """The scene's features for every cell and the :class:`RoutePlan` that served them.

    A relaxation scene, or a dynamic scene whose channels are quasi-static only,
    uses the closed forms (no DQM system is built, no dynamic solve). For
    dynamic scenes ``route`` (default: the scene's ``solver.route``) selects
    ``steady`` (no time series; refuses cells outside its validity, see
    :mod:`brushmap.forward.validity`), ``exact``, ``reference`` or ``auto``
    (steady where valid, exact for the others, batched by
    ``CHUNK_SIZE["exact"]``); ``qs_force_N`` comes from the closed form on the
    steady route and from the quasi-static run otherwise. Only the features
    listed in the scene's channels are returned (all when empty).
    """
    route = resolve_route(scene, route)
    feats, served, validity = _features(scene, cell, route)
    n = cell.n_cells
    if validity is None:
        plan = RoutePlan(route, np.full(n, served, dtype=object), np.full(n, "", dtype=object))
    else:
        served_by = np.where(validity.ok, "steady", fallback_route(scene)).astype(object)
        plan = RoutePlan(route, served_by, validity.reason)
    return feats, plan


def scene_features(
    scene: Scene, cell: CellParams, route: str | None = None
) -> dict[str, FloatArray]:
    """The scene's features for every cell (:func:`scene_features_routed` without the plan)."""
    return _features(scene, cell, resolve_route(scene, route))[0]


def _segmented_validity(scene: Scene, cell: CellParams) -> SteadyValidity:
    """Where the steady route of a measured (segmented) protocol is within the noise."""
    from .segmented import segmented_steady_valid

    ok, reason = segmented_steady_valid(scene, cell)
    return SteadyValidity(np.asarray(ok, dtype=bool), np.asarray(reason, dtype=object))


def _segmented(scene: Scene, cell: CellParams, route: str):
    """Features of a measured protocol (MODEL.md §9) on steady, exact or auto.

    The result is a :class:`~brushmap.forward.segmented.FlaggedFeatures` (its ``flags``
    and ``notes`` say where and why ``qs_force_N`` is NaN: the indentation not reached).
    """
    from .segmented import FlaggedFeatures, segmented_features

    if route == "reference":
        raise RouteError(
            "reference route: not available for a segmented (measured) protocol; use "
            "route='exact' (the time-domain route) or route='auto'"
        )
    if route == "exact":
        return segmented_features(scene, cell, "exact"), "exact", None
    val = _segmented_validity(scene, cell)
    if route == "steady":
        if val.n_refused:
            raise _refusal(val, None)
        return segmented_features(scene, cell, "steady"), "steady", val
    from .segmented import stage_change_after_modulation

    lost = ~val.ok & stage_change_after_modulation(scene, cell)
    parts = {}
    for r, sel in (("steady", val.ok), ("exact", ~val.ok & ~lost)):
        if sel.any():
            parts[r] = (np.nonzero(sel)[0], segmented_features(scene, cell.take(sel), r))
    names = scene.features
    feats = {}
    for k in names:
        v = np.full(cell.n_cells, np.nan)
        for idx, f in parts.values():
            v[idx] = f[k]
        feats[k] = v
    flags, notes = {}, {}
    for idx, f in parts.values():
        for k, m in f.flags.items():
            flags.setdefault(k, np.zeros(cell.n_cells, dtype=bool))[idx] = m
        notes.update(f.notes)
    if lost.any():
        for k in names:
            flags[k] = flags.get(k, np.zeros(cell.n_cells, dtype=bool)) | lost
        notes["stage_change"] = (
            f"{int(lost.sum())} of {cell.n_cells} cells change brush stage during the "
            "modulation segments, which neither route represents: all their features are NaN"
        )
    served = "steady" if len(parts) == 1 and "steady" in parts else "steady|exact"
    if len(parts) == 1 and "exact" in parts:
        served = "exact"
    return FlaggedFeatures(feats, flags, notes), served, val


def _power_law_route(scene: Scene, route: str) -> None:
    """The routes of a power-law cell (MODEL.md §12): the steady route of a measured
    (segmented) protocol, which ``auto`` takes; every other route or protocol refuses in
    one line naming the law and the route."""
    from .power_law_segmented import refuse_power_law

    if scene.protocol.kind != "segmented":
        refuse_power_law(
            scene,
            f"route {route!r} of a {scene.protocol.kind} protocol",
            "MODEL.md §12: the paper's protocols run the SLS closed forms, the DQM beam's "
            "ODE routes and a steady route whose slow transient is the SLS's pole",
        )
    if route not in ("steady", "auto"):
        why = (
            "MODEL.md §12: no ODE form"
            if route == "exact"
            else "MODEL.md §12: the reference route integrates the ODE form"
        )
        refuse_power_law(scene, f"route {route!r}", why)


def _features(
    scene: Scene, cell: CellParams, route: str
) -> tuple[dict[str, FloatArray], str, SteadyValidity | None]:
    """Features, the route that served every cell (or ``steady|exact`` per the validity)."""
    p = scene.protocol
    if scene.cell.power_law:
        from .power_law_segmented import power_law_segmented_features

        _power_law_route(scene, route)
        return power_law_segmented_features(scene, cell), "steady", None
    if p.kind == "segmented":
        return _segmented(scene, cell, route)
    wanted = scene.features
    if route == "exact":
        _refuse_exact(scene)
    if _closed_form_only(scene) and curved_contact(scene) is not None:
        return _contact_quasistatic(scene, cell), "closed-form", None
    if _closed_form_only(scene):
        bp = beam_properties(scene.cantilever)
        law = CellLaw.of(scene.cell)
        qs = quasistatic_response(
            cell,
            bp,
            np.array([p.record_s]),
            step_m=p.step_m,
            velocity_m_per_s=p.velocity_m_per_s,
            law=law,
        )
        feats = {"qs_force_N": qs.final_force_N}
        if p.kind == "relaxation":
            feats = relaxation_closed_form(cell, bp, p.step_m, law=law) | feats
        return {k: feats[k] for k in wanted}, "closed-form", None
    if route in ("exact", "reference"):
        return _time_domain_features(scene, cell, route), route, None
    feats, val = _steady_route(scene, cell)
    fb = fallback_route(scene)
    if route == "steady" and val.n_refused:
        raise _refusal(val, None, fb)
    bad = np.nonzero(~val.ok)[0]
    size = CHUNK_SIZE[fb]
    for i in range(0, bad.size, size):
        idx = bad[i : i + size]
        ex, _ = exact_lenient(scene, cell.take(idx), fb)
        for k in feats:
            feats[k] = np.array(feats[k], dtype=np.float64, copy=True)
            feats[k][idx] = ex[k]
    return feats, "steady", val


def exact_lenient(
    scene: Scene, cell: CellParams, route: str = "exact"
) -> tuple[dict[str, FloatArray], list[str]]:
    """The exact route's features, with NaN (and the reason) for cells it refuses.

    ``route = "reference"`` does the same on the reference route (the fallback of
    ``auto`` under a curved tip, which refuses e.g. a tip that leaves the cell).

    ``auto`` uses it for the cells the steady route does not serve: a cell the exact
    route cannot serve either (e.g. a brush chattering on its critical stress, more
    than 16 switches within one sample; a switching cell on a barely damped beam) gets
    NaN features instead of failing the whole batch. The batch is tried at once; on a
    :class:`RouteError` its cells are run one by one, so only the refused ones are lost.
    Returns the features and one reason per cell ("" where served).
    """
    if scene.cell.power_law:
        _power_law_route(scene, route)
    try:
        return _time_domain_features(scene, cell, route), [""] * cell.n_cells
    except RouteError:
        pass
    rows, reasons = [], []
    for i in range(cell.n_cells):
        try:
            rows.append(_time_domain_features(scene, cell.take([i]), route))
            reasons.append("")
        except RouteError as err:
            rows.append(None)
            reasons.append(str(err))
    names = next((list(r) for r in rows if r is not None), list(scene.features))
    feats = {k: np.array([r[k][0] if r is not None else np.nan for r in rows]) for k in names}
    return feats, reasons


def _time_domain_features(scene: Scene, cell: CellParams, route: str) -> dict[str, FloatArray]:
    """Features from the exact or reference route's time series (FFT, MODEL.md §6)."""
    p = scene.protocol
    if scene.cell.power_law:
        _power_law_route(scene, route)
    spectral, qs_force = [], None
    for i, dr in enumerate(drives(p)):
        sig = _signals_for(scene, cell, route, dr, dynamic=True, quasistatic=(i == 0))
        if i == 0:
            u_qs, qs_force = sig.u_quasistatic_m, sig.final_force_quasistatic_N
        spectral.append(
            spectral_features(sig.u_dynamic_m - u_qs, dr.sample_rate_Hz, dr.frequency_Hz, p.band_Hz)
        )
    feats = _assemble(p, qs_force, spectral)
    return {k: feats[k] for k in scene.features}


def _signals_for(
    scene: Scene,
    cell: CellParams,
    route: str,
    drive: Drive,
    *,
    dynamic: bool = True,
    quasistatic: bool = True,
) -> Signals:
    s = scene.solver
    if route == "exact":
        _refuse_exact(scene)
        return exact_lti(
            cell,
            scene.cantilever,
            drive,
            dqm_points=s.dqm_points,
            dynamic=dynamic,
            quasistatic=quasistatic,
            law=CellLaw.of(scene.cell),
        )
    if route == "reference":
        return reference(
            cell,
            scene.cantilever,
            drive,
            dqm_points=s.dqm_points,
            rtol=s.rtol,
            atol_m=s.atol_m,
            max_steps=s.max_steps,
            dynamic=dynamic,
            quasistatic=quasistatic,
            law=CellLaw.of(scene.cell),
            contact=curved_contact(scene),
        )
    raise ValueError(f"route {route!r} gives no time series; use exact or reference")


def scene_signals(scene: Scene, cell: CellParams, route: str = "exact") -> list[Signals]:
    """Time series of every drive of the scene (relaxation: the closed form sampled).

    A ``segmented`` scene returns one :class:`~brushmap.forward.segmented.SegmentedSignals`
    (its segments, like a measured curve's) instead of a list of :class:`Signals`.
    """
    p = scene.protocol
    if scene.cell.power_law:
        from .power_law_segmented import refuse_power_law

        refuse_power_law(
            scene,
            f"the time series (route {route!r})",
            "MODEL.md §12: the time-domain routes integrate the ODE form, which the power "
            "law does not have; its steady route gives features only",
        )
    if p.kind == "segmented":
        from .segmented import segmented_signals

        return segmented_signals(scene, cell, route)
    if p.kind == "relaxation":
        bp = beam_properties(scene.cantilever)
        t = np.arange(p.n_samples) / p.sample_rate_Hz
        qs = quasistatic_response(
            cell,
            bp,
            t,
            step_m=p.step_m,
            velocity_m_per_s=p.velocity_m_per_s,
            end_s=p.record_s,
            law=CellLaw.of(scene.cell),
        )
        z = np.zeros_like(qs.force_N)
        return [
            Signals(
                t,
                z,
                qs.tip_deflection_m,
                z,
                qs.force_N,
                qs.final_force_N,
                np.zeros(cell.n_cells),
                qs.n_switches,
                "closed-form",
            )
        ]
    return [_signals_for(scene, cell, route, dr) for dr in drives(p)]


__all__ += ["protocol_features"]
