"""Model-free products of a measured modulation: F*/δ* and Young's E′, E″ (MODEL.md §10).

Per pixel and modulation frequency f (ω = 2πf), from the lock-in's complex ratio
X = Z_d / Z_h of the deflection to the measured height (:mod:`brushmap.data.afm.microrheology`):

* **Contact stiffness** (no drag correction): F = k·d and δ = z − d, with z the base's
  travel towards the sample. JPK heights grow away from the sample, so z* = −h* and

      F*/δ* = k d* / (−h* − d*) = −k X / (1 + X),

  ``contact_stiffness_<f>Hz_real_N_per_m`` / ``..._imag_N_per_m``.
* **Young's storage and loss moduli** by the linearisation of MODEL.md §10 (Alcaraz et al.
  2003), drag-corrected with the lever's drag b on its absolute velocity, i.e. the lever
  body's, which moves with the base (the lumped lever: k d = F_cell + b ż, so
  F*/δ* = K_cell + iωb z*/δ*, z*/δ* = 1/(1 + X)):

      E*(ω) = E′ + iE″ = (F*/δ* − iωb z*/δ*) / ((dF/dδ at δ₀)/E)
            = −(kX + iωb) / ((1 + X) · (dF/dδ at δ₀)/E),

  which is MODEL.md §10's (F*/δ* − iωb)/(...) where the deflection is small against the
  base motion (d* ≪ z*). **Decision (measured):** the drag acts on the base's velocity, not
  the tip's: b is fitted over the map with that model
  (:func:`brushmap.data.afm.microrheology.fit_drag_coefficient`, χ²/dof 3.3, against 99.5 with
  the drag on the tip's velocity — the lumped lever of ``brushmap/forward/lever.py`` makes
  the same choice), and on the shared map (sphere R = 5 µm) it gives E′ = 215, 218, 281,
  310, 396, 436 Pa at 1–300 Hz (median over pixels), a weak power law, where the
  literal (F*/δ* − iωb) form gives 215, 218, 279, 297, 256 and −459 Pa (|d*/z*| = 0.34 and
  0.78 at 100 and 300 Hz);

  (dF/dδ at δ₀)/E = :func:`brushmap.forward.contact.linearised_stiffness_factor_m` of the
  tip law at the modulation's operating indentation δ₀ (``operating_indentation_<f>Hz_m``:
  the mean deflection-corrected indentation over the segment, counted from the Hertz
  fit's contact height; it includes the pause's and the earlier segments' creep).

Standard errors (decision): the lock-in's. Each quadrature of X has the standard error
σ_X = √((σ_d/A)² + |X|²(σ_A/A)²) (σ_d the deflection's, σ_A the excitation's error, A the
excitation amplitude); F*/δ* and E* are analytic in X, so their quadratures have the
errors k σ_X / |1 + X|² and |k − iωb| σ_X / (|1 + X|² · factor). The uncertainty of
δ₀ (through the contact height) and of b is not propagated: δ₀ enters as √δ₀ (sphere),
so the contact height's few-nm error moves E by < 1 % on the shared map; b's error shifts
E″ by ω·se(b)/factor and is stated with b in the map's attributes.
"""

from __future__ import annotations

import numpy as np

from brushmap.forward.contact import ContactLaw, linearised_stiffness_factor_m

__all__ = ["contact_stiffness_N_per_m", "drag_from_scene", "youngs_moduli_Pa"]


def contact_stiffness_N_per_m(
    ratio: np.ndarray,
    ratio_se: np.ndarray,
    spring_constant_N_per_m: float | np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """F*/δ* = −kX/(1 + X) and the standard error of each of its quadratures.

    Parameters
    ----------
    ratio : complex ndarray
        X = Z_deflection / Z_height (any shape).
    ratio_se : ndarray
        Standard error of each quadrature of X (same shape).
    spring_constant_N_per_m : float or ndarray
        k (broadcast against ``ratio``).

    Returns
    -------
    stiffness : complex ndarray
        F*/δ* [N/m]; NaN where X = −1 (the lever does not move the tip).
    se : ndarray
        k σ_X / |1 + X|² [N/m].
    """
    x = np.asarray(ratio, dtype=complex)
    k = np.asarray(spring_constant_N_per_m, dtype=float)
    den = 1.0 + x
    with np.errstate(divide="ignore", invalid="ignore"):
        kc = np.where(den != 0, -k * x / den, np.nan + 0j)
        se = np.where(den != 0, k * np.asarray(ratio_se, dtype=float) / np.abs(den) ** 2, np.nan)
    return kc, se


def youngs_moduli_Pa(
    ratio: np.ndarray,
    ratio_se: np.ndarray,
    spring_constant_N_per_m: float | np.ndarray,
    frequency_Hz: float | np.ndarray,
    drag_N_s_per_m: float,
    law: ContactLaw,
    operating_indentation_m: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """E′, E″ and their standard error (MODEL.md §10 linearisation, module docstring).

    Parameters
    ----------
    ratio, ratio_se : ndarray
        X = Z_deflection / Z_height (complex) and the error of each quadrature.
    spring_constant_N_per_m : float or ndarray
        k.
    frequency_Hz : float or ndarray
        Modulation frequency (broadcast).
    drag_N_s_per_m : float
        The lever's drag b (0: no correction).
    law : ContactLaw
        The tip's law (not the column).
    operating_indentation_m : ndarray
        δ₀ (broadcast); δ₀ ≤ 0 (no contact) gives NaN.

    Returns
    -------
    storage, loss, se : ndarray
        E′, E″ [Pa] and the standard error of each [Pa].

    Raises
    ------
    ValueError
        For the column law or a negative or non-finite drag.
    """
    if law.is_column:
        raise ValueError("the column contact has no tip: no Young's moduli (MODEL.md §10)")
    b = float(drag_N_s_per_m)
    if not (np.isfinite(b) and b >= 0):
        raise ValueError(f"drag_N_s_per_m = {b!r}: expected a finite value >= 0")
    d0 = np.asarray(operating_indentation_m, dtype=float)
    w = 2.0 * np.pi * np.asarray(frequency_Hz, dtype=float)
    factor = linearised_stiffness_factor_m(law, d0)
    factor = np.where(d0 > 0, factor, np.nan)
    x = np.asarray(ratio, dtype=complex)
    k = np.asarray(spring_constant_N_per_m, dtype=float)
    den = np.where(1.0 + x != 0, 1.0 + x, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):  # NaN where X = −1 or δ₀ ≤ 0
        cell = -(k * x + 1j * w * b) / den  # F*/δ* − iωb z*/δ*
        se = np.abs(k - 1j * w * b) * np.asarray(ratio_se, dtype=float) / np.abs(den) ** 2
        e_star = cell / factor
        return e_star.real, e_star.imag, se / factor


def drag_from_scene(scene) -> tuple[float | None, str]:
    """The lever's drag b of a scene, and where it came from.

    ``[cantilever] drag_N_s_per_m`` when set (the lumped lever of a measured scene);
    else a given beam damping ``damping_N_s_per_m2`` γ converted back, b = 3γl/8 (the
    derived scenes model the fitted drag c as γ = 8c/(3l), :mod:`brushmap.data.afm.measured_scene`);
    else ``None`` (the caller fits it over the map). The quality-factor damping of the
    paper's beam (air) is not a drag in liquid and is not used.
    """
    if scene is None:
        return None, ""
    lever = scene.cantilever
    if lever.drag_N_s_per_m is not None:
        return float(lever.drag_N_s_per_m), "the scene's [cantilever] drag_N_s_per_m"
    if lever.damping_N_s_per_m2 is not None:
        b = 3.0 * float(lever.damping_N_s_per_m2) * float(lever.length_m) / 8.0
        return b, "the scene's beam damping gamma as b = 3 gamma l / 8"
    return None, ""
