"""The lever of a scene at a drive frequency: the DQM beam or the lumped lever (MODEL.md §10).

Every frequency-domain route writes the tip response through two coefficients,

    w_tip = H_A(ω) w₀ + H_P(ω) P,

w₀ the fixed end's (base) displacement and P the tip load (both complex amplitudes,
positive away from the cell), so the bending deflection under a cell of tip impedance
Z = P/Δd is U = A(H_A/(1 + H_P Z) − 1) per base amplitude A
(:func:`brushmap.forward.steady.harmonic_response`). This module gives (H_A, H_P) and the
static compliance for both levers of :class:`brushmap.scene.Cantilever`:

``model = "beam"``
    The paper's Euler–Bernoulli beam discretised by DQM (Eqs. 13–21),
    :func:`brushmap.forward.steady.beam_coefficients`.

``model = "lumped"`` (a measured scene's lever, MODEL.md §10)
    A massless spring k (the file's spring constant) with a drag coefficient b
    (``drag_N_s_per_m``) on the lever's absolute velocity. Force balance on the lever,
    deflection u = w_tip − w₀ positive away from the cell:

        k u = P − b ẇ_abs,   ẇ_abs = ẇ₀ + φ u̇,

    so, at ω, U (k + iωbφ) = P − iωb W₀ and

        H_A = (k + iωb(φ − 1)) / (k + iωbφ),   H_P = 1 / (k + iωbφ),   H_s = 1/k.

    The deflection per base amplitude under a contact of stiffness K(ω) is then
    U/A = −(K + iωb)/(k + K + iωbφ) (a free lever: −iωb/(k + iωbφ); a rigid contact:
    −1).

    **Decision (which velocity, measured):** φ = 0, the drag acts on the base (the
    lever body's) absolute velocity, :data:`DRAG_ON_TIP_VELOCITY` = False. On the
    shared microrheology map (16 pixels × 6 frequencies, 1–300 Hz) the drag fit of
    :func:`brushmap.data.afm.microrheology.fit_drag_coefficient`, which is the φ = 0 lever,
    gives b = 3.04·10⁻⁶ N s/m at χ²/dof 3.3 with the reported standard errors; the same
    fit with φ = 1 (drag on the tip's absolute velocity ẇ₀ + u̇) gives χ²/dof 99.5
    (``benchmarks/bench_lever.py``, one run): the data reject it. The φ = 1 lever is
    kept as an option of :func:`lumped_coefficients` for that comparison. A physical
    reading: the drag of a cantilever in liquid is spread over its length, and where the
    tip is held by the cell most of the lever still moves with its base.

    Valid for drive frequencies well below the lever's resonance in liquid (the lumped
    lever has no mass): the shared map's lever (k ≈ 9.7 mN/m, soft silicon-nitride
    lever) has its first resonance in liquid at a few kHz, ten times the highest
    modulation (300 Hz).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..scene import Cantilever
from .steady import BeamCoefficients, beam_coefficients

__all__ = [
    "DRAG_ON_TIP_VELOCITY",
    "is_lumped",
    "lever_coefficients",
    "lever_spring_constant_N_per_m",
    "lumped_coefficients",
]

#: Decision (module docstring): the lumped lever's drag acts on the base velocity.
DRAG_ON_TIP_VELOCITY = False


def is_lumped(cantilever: Cantilever) -> bool:
    """True for a lumped lever (``[cantilever] model = "lumped"``)."""
    return cantilever.model == "lumped"


def lever_spring_constant_N_per_m(cantilever: Cantilever) -> float:
    """k of the lever: the lumped lever's given k, or the beam's 3EI/l³ (equal to the given
    k when the scene gives one: the beam takes the width that makes it so)."""
    if is_lumped(cantilever):
        return float(cantilever.spring_constant_N_per_m)
    from .cantilever import beam_properties

    return float(beam_properties(cantilever).spring_constant_N_per_m)


def lumped_coefficients(
    spring_constant_N_per_m: float,
    drag_N_s_per_m: float,
    omega: ArrayLike,
    drag_on_tip_velocity: bool = DRAG_ON_TIP_VELOCITY,
) -> BeamCoefficients:
    """(H_A, H_P, H_s) of the lumped lever (module docstring) at the angular frequencies
    ``omega`` [rad/s]."""
    k = float(spring_constant_N_per_m)
    b = float(drag_N_s_per_m)
    phi = 1.0 if drag_on_tip_velocity else 0.0
    om = np.atleast_1d(np.asarray(omega, dtype=np.float64))
    den = k + 1j * om * b * phi
    return BeamCoefficients(om, (k + 1j * om * b * (phi - 1.0)) / den, 1.0 / den, 1.0 / k)


def lever_coefficients(
    cantilever: Cantilever, omega: ArrayLike, dqm_points: int = 9
) -> BeamCoefficients:
    """(H_A, H_P, H_s) of the scene's lever at ``omega``: the DQM beam
    (:func:`brushmap.forward.steady.beam_coefficients`, unchanged) or the lumped lever."""
    if is_lumped(cantilever):
        b = cantilever.drag_N_s_per_m or 0.0
        return lumped_coefficients(cantilever.spring_constant_N_per_m, b, omega)
    return beam_coefficients(cantilever, omega, dqm_points)
