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

Steady-state route (features only, no time series): Δu over the record is the
steady sinusoid Im(U e^{iωt}) plus the slow transient c e^{s_p t} of
:func:`brushmap.forward.dynamic.steady_state`. Both have closed-form DFTs —
the sinusoid fills bin k_f = fT only, the exponential gives
X_k = c (1 − rⁿ)/(1 − r e^{−2πik/n}), r = e^{s_p/f_s}, whose magnitude falls
monotonically with k — so the features need bins 0, 1 and k_f only. What the
steady route leaves out is the beam's own ring-down (τ = 2Q/ω₁ ≈ 1 ms) and the
beam inertia in the slow transient (O(s_p²/ω₁²)); the difference from exact LTI
+ FFT is measured in the tests and in ``brushmap bench accuracy``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..scene import Protocol, Scene, protocol_features, sweep_feature_names
from .cantilever import beam_properties
from .cell import CellParams
from .dynamic import (
    Drive,
    RouteError,
    Signals,
    beam_coefficients,
    exact_lti,
    reference,
    steady_state,
)
from .quasistatic import quasistatic_response, relaxation_closed_form

FloatArray = NDArray[np.float64]

__all__ = [
    "ROUTES",
    "amplitude_spectrum",
    "drives",
    "scene_features",
    "scene_signals",
    "spectral_features",
    "wrap_phase",
]

ROUTES = ("steady", "exact", "reference")


def wrap_phase(phi: FloatArray) -> FloatArray:
    """Wrap to (−π, π]."""
    return np.pi - np.mod(np.pi - np.asarray(phi), 2 * np.pi)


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


def _check_no_dithered_switch(
    ops,
    qs_stage: NDArray,
    qs_force: FloatArray,
    U,
    omega: float,
    amplitude_m: float,
    contact_area_m2: float,
) -> None:
    """The steady route linearises about the stage at t = T; refuse cells whose stress
    swings across the critical stress there (the two-stage law switches every period)."""
    sc = ops.critical_stress_Pa
    two = np.isfinite(sc)
    if not two.any():
        return
    idx = np.arange(qs_stage.shape[0])
    p1, q0, q1 = ops.p1_s[qs_stage, idx], ops.q0_Pa[qs_stage, idx], ops.q1_Pa_s[qs_stage, idx]
    E = (q0 + 1j * omega * q1) / (1 + 1j * omega * p1)
    sigma_amp = np.abs(E * (U + amplitude_m)) / ops.total_length_m
    sigma_T = qs_force / contact_area_m2
    bad = two & (np.abs(sigma_T - sc) <= sigma_amp)
    if bad.any():
        i = int(np.argmax(bad))
        raise RouteError(
            f"steady route: cell {i}'s stress ({sigma_T[i]:.4g} ± {sigma_amp[i]:.3g} Pa) dithers "
            f"across its critical stress {sc[i]:.4g} Pa, so its brush switches stage every "
            f"period ({int(bad.sum())} such cells); the steady route cannot represent that — "
            "use --route exact"
        )


def _steady_spectral(
    cell: CellParams, scene: Scene, qs_stage: NDArray, qs_force: FloatArray | None = None
) -> list[dict]:
    p = scene.protocol
    bp = beam_properties(scene.cantilever)
    ops = cell.stage_operators()
    freqs = np.asarray(p.dither_frequency_Hz)
    coeffs = beam_coefficients(scene.cantilever, 2 * np.pi * freqs, scene.solver.dqm_points)
    n = p.n_samples
    fs = p.sample_rate_Hz
    out = []
    for j, fd in enumerate(freqs):
        ss = steady_state(ops, qs_stage, coeffs, j, bp.contact_area_m2, p.dither_amplitude_m)
        U, sp, c = ss["U"], ss["pole_per_s"], ss["transient_m"]
        if qs_force is not None:
            _check_no_dithered_switch(
                ops, qs_stage, qs_force, U, 2 * np.pi * fd, p.dither_amplitude_m, bp.contact_area_m2
            )
        kf = int(round(fd * p.record_s))
        r = np.exp(sp / fs)
        rn = np.exp(sp * n / fs)

        def X_exp(k: int, r=r, rn=rn, c=c):
            return c * (1 - rn) / (1 - r * np.exp(-2j * np.pi * k / n))

        # Im(U e^{iωt}) = |U| sin(ωt + arg U) → DFT bin k_f = (n/2)|U| e^{i(arg U − π/2)}
        Xk = 0.5 * n * U * np.exp(-0.5j * np.pi) + X_exp(kf)
        a0 = np.abs(X_exp(0)) / n
        a1 = 2 * np.abs(X_exp(1)) / n
        df = 1.0 / p.record_s
        lf_is_dc = a0 > a1
        out.append(
            {
                "hf_amplitude_m": 2 * np.abs(Xk) / n,
                "hf_phase_rad": wrap_phase(np.angle(Xk) + np.pi / 2),
                "lf_amplitude_m": np.where(lf_is_dc, a0, a1),
                "peak_interval_Hz": kf * df - np.where(lf_is_dc, 0.0, df),
            }
        )
    return out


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


def scene_features(
    scene: Scene, cell: CellParams, route: str | None = None
) -> dict[str, FloatArray]:
    """The scene's features for every cell, computing only what the scene needs.

    A relaxation scene, or a dynamic scene whose channels are quasi-static only,
    uses the closed forms (no DQM system is built, no dynamic solve). For
    dynamic scenes ``route`` (default: the scene's ``solver.route``) selects
    steady (no time series), exact or reference; ``qs_force_N`` comes from the
    closed form on the steady route and from the quasi-static run otherwise.
    Only the features listed in the scene's channels are returned (all when empty).
    """
    route = route or scene.solver.route
    if route not in ROUTES:
        raise ValueError(f"route = {route!r}; expected one of {', '.join(ROUTES)}")
    p = scene.protocol
    if p.kind == "segmented":
        # measured protocols (MODEL.md §9): a FlaggedFeatures dict (flags/notes of NaNs)
        from .segmented import segmented_features

        return segmented_features(scene, cell, route)
    wanted = scene.features
    bp = beam_properties(scene.cantilever)
    if p.kind == "relaxation":
        feats = relaxation_closed_form(cell, bp, p.step_m)
        qs = quasistatic_response(
            cell, bp, np.array([p.record_s]), step_m=p.step_m, velocity_m_per_s=p.velocity_m_per_s
        )
        feats["qs_force_N"] = qs.final_force_N
        return {k: feats[k] for k in wanted}
    need_dynamic = any(k != "qs_force_N" for k in wanted)
    if route == "steady":
        qs = quasistatic_response(
            cell, bp, np.array([p.record_s]), step_m=p.step_m, velocity_m_per_s=p.velocity_m_per_s
        )
        spectral = (
            _steady_spectral(cell, scene, (qs.stage - 1).astype(np.int64), qs.final_force_N)
            if need_dynamic
            else []
        )
        if not need_dynamic:
            return {"qs_force_N": qs.final_force_N}
        feats = _assemble(p, qs.final_force_N, spectral)
        return {k: feats[k] for k in wanted}
    if not need_dynamic:
        # quasi-static channels only: the closed form on every route (no dynamic solve)
        qs = quasistatic_response(
            cell, bp, np.array([p.record_s]), step_m=p.step_m, velocity_m_per_s=p.velocity_m_per_s
        )
        return {"qs_force_N": qs.final_force_N}
    spectral, qs_force = [], None
    for i, dr in enumerate(drives(p)):
        sig = _signals_for(scene, cell, route, dr, dynamic=True, quasistatic=(i == 0))
        if i == 0:
            u_qs, qs_force = sig.u_quasistatic_m, sig.final_force_quasistatic_N
        spectral.append(
            spectral_features(sig.u_dynamic_m - u_qs, dr.sample_rate_Hz, dr.frequency_Hz, p.band_Hz)
        )
    feats = _assemble(p, qs_force, spectral)
    return {k: feats[k] for k in wanted}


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
        return exact_lti(
            cell,
            scene.cantilever,
            drive,
            dqm_points=s.dqm_points,
            dynamic=dynamic,
            quasistatic=quasistatic,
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
        )
    raise ValueError(f"route {route!r} gives no time series; use exact or reference")


def scene_signals(scene: Scene, cell: CellParams, route: str = "exact") -> list[Signals]:
    """Time series of every drive of the scene (relaxation: the closed form sampled).

    A ``segmented`` scene returns one :class:`~brushmap.forward.segmented.SegmentedSignals`
    (its segments, like a measured curve's) instead of a list of :class:`Signals`.
    """
    p = scene.protocol
    if p.kind == "segmented":
        from .segmented import segmented_signals

        return segmented_signals(scene, cell, route)
    if p.kind == "relaxation":
        bp = beam_properties(scene.cantilever)
        t = np.arange(p.n_samples) / p.sample_rate_Hz
        qs = quasistatic_response(
            cell, bp, t, step_m=p.step_m, velocity_m_per_s=p.velocity_m_per_s, end_s=p.record_s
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
