"""Feature measurement noise: one model for every channel (MODEL.md §7, revised).

This module is the only place the noise model is written. Populations and maps draw
from :func:`add_feature_noise`; the likelihood (:mod:`brushmap.inference.model`), the
Bayes ceiling (:mod:`brushmap.studies.ceiling`) and the classifier's transforms read
:func:`feature_noise_sd` and :func:`noise_floor`.

The model (Decision, MODEL.md §7 revised)
-----------------------------------------
*Spectral components* (``hf_amplitude_m``/``hf_phase_rad``, the sweep pairs
``hf_amplitude_<f>Hz_m``/``hf_phase_<f>Hz_rad``, and ``lf_amplitude_m``, which has no
phase channel). The instrument measures a component as a complex amplitude
``X = A·e^{iφ}``: a gain error g ~ N(0, r²) (``relative``, 2 %) multiplies A and leaves
φ alone, the instrument's own phase error δ ~ N(0, σ_φ0²) (``phase_rad``) shifts φ, and
additive noise of the signal puts complex Gaussian noise on X whose two quadratures
each have sd σ_A (``amplitude_m``)::

    X_meas = (1 + g)·A·e^{i(φ + δ)} + σ_A·(n₁ + i n₂),   n₁, n₂ ~ N(0, 1),
    A_meas = |X_meas|,   φ_meas = arg X_meas ∈ (−π, π].

For A ≫ σ_A the amplitude error is radial and the phase error tangential, independent
of each other, with

    sd(A) = √(σ_A² + (r·A)²),    sd(φ) = √((σ_A/A)² + σ_φ0²).

At A ≈ 60 pm and σ_A = 1.5 pm that is sd(φ) ≈ 0.025 rad — not the 1e-3 rad of the
phase floor alone, which the first version of the model used (and which made the phase
look like the most informative channel). For A ≲ σ_A, |X| is Rice-distributed and the
phase nearly uniform: :func:`feature_noise_sd` caps sd(φ) at π/√3, the sd of a phase
uniform on (−π, π], so that a Gaussian likelihood never claims more than "no
information" (e.g. ``lf_amplitude_m`` of the cervical cells, ≈ 1e-14 m under a
1.5e-12 m floor).

*Other channels.* Forces (``*_N``) and rates (``*_per_s``) have sd² = (r·|x|)² + floor²
(floors ``force_N`` and ``rate_per_s``); frequencies (``*_Hz``) have their floor only
(one bin, ``frequency_Hz``): a 2 % error of a peak frequency has no physical meaning.
Forces and rates are Gaussian on the real line (no folding).

Random streams: :func:`add_feature_noise` draws, in sorted order of the channel names,
four standard normals per cell for each spectral amplitude (g, n₁, n₂, δ) and one per
cell for every other channel except phases (a phase is drawn with its amplitude), so
the same generator state gives the same noisy table whatever the column order.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping

import numpy as np

from ...scene import Noise

__all__ = [
    "PHASE_SD_MAX_RAD",
    "add_feature_noise",
    "amplitude_partner",
    "feature_noise_sd",
    "noise_floor",
    "phase_partner",
    "with_partners",
]

#: sd of a phase uniform on (−π, π]: the cap of sd(φ) when A ≲ σ_A.
PHASE_SD_MAX_RAD = math.pi / math.sqrt(3.0)

_PHASE = re.compile(r"^hf_phase(_[0-9a-z.+-]+Hz)?_rad$")
_AMPL = re.compile(r"^hf_amplitude(_[0-9a-z.+-]+Hz)?_m$")


def amplitude_partner(phase_name: str) -> str | None:
    """The amplitude channel whose component a phase channel belongs to, or None.

    ``hf_phase_rad`` → ``hf_amplitude_m``; ``hf_phase_100Hz_rad`` →
    ``hf_amplitude_100Hz_m``.
    """
    m = _PHASE.match(phase_name)
    return None if m is None else f"hf_amplitude{m.group(1) or ''}_m"


def phase_partner(amplitude_name: str) -> str | None:
    """The phase channel of an HF amplitude channel (inverse of :func:`amplitude_partner`)."""
    m = _AMPL.match(amplitude_name)
    return None if m is None else f"hf_phase{m.group(1) or ''}_rad"


def _is_spectral_amplitude(name: str) -> bool:
    return "amplitude" in name and name.endswith("_m")


def noise_floor(name: str, noise: Noise) -> float:
    """Absolute noise floor of channel ``name`` (its sd where the relative part vanishes).

    For a phase this is the instrument's phase error σ_φ0 alone; the amplitude-dependent
    part is in :func:`feature_noise_sd`.

    Raises
    ------
    KeyError
        If ``name`` is not a channel with a noise model.
    """
    from ..afm.brush_fit import steric_noise_floor

    steric = steric_noise_floor(name)
    if steric is not None:  # the brush fit's channels (carry their curve's noise)
        return steric
    if name.endswith("_N"):
        return float(noise.force_N)
    if _is_spectral_amplitude(name):
        return float(noise.amplitude_m)
    if name.endswith("_rad"):
        return float(noise.phase_rad)
    if name.endswith("_Hz"):
        return float(noise.frequency_Hz)
    if name.endswith("_per_s"):
        return float(noise.rate_per_s)
    raise KeyError(f"no noise model for feature {name!r}")


def _relative(name: str, noise: Noise) -> float:
    if name.endswith(("_N", "_per_s")) or _is_spectral_amplitude(name):
        return float(noise.relative)
    return 0.0


def feature_noise_sd(
    name: str,
    values,
    noise: Noise,
    features: Mapping[str, object] | None = None,
    xp=np,
):
    """Standard deviation of the measurement noise of channel ``name`` (MODEL.md §7).

    Parameters
    ----------
    name : str
        Channel name.
    values : array_like
        Noise-free values of the channel (for a phase they are not used).
    noise : Noise
        The scene's noise settings.
    features : mapping, optional
        Other channels' noise-free values; a phase channel needs its amplitude
        (:func:`amplitude_partner`) from here.
    xp : module
        Array namespace (``numpy`` or ``pytensor.tensor``), for the likelihood.

    Returns
    -------
    array
        sd(A) = √(σ_A² + (r A)²) for amplitudes, √((σ_A/A)² + σ_φ0²) capped at π/√3 for
        phases, √((r x)² + floor²) for forces and rates, the floor for frequencies.

    Raises
    ------
    KeyError
        If ``name`` has no noise model, or a phase's amplitude is not in ``features``.
    """
    floor = noise_floor(name, noise)
    if name.endswith("_rad"):
        partner = amplitude_partner(name)
        if partner is None or features is None or partner not in features:
            raise KeyError(
                f"the noise sd of phase channel {name!r} depends on its amplitude "
                f"{partner or '(unknown)'}; pass it in `features` (MODEL.md §7)"
            )
        amp = features[partner]
        with np.errstate(divide="ignore"):
            var = (float(noise.amplitude_m) / amp) ** 2 + floor**2
        return xp.minimum(xp.sqrt(var), PHASE_SD_MAX_RAD)
    rel = _relative(name, noise)
    return xp.sqrt((rel * values) ** 2 + floor**2)


def add_feature_noise(
    features: Mapping[str, np.ndarray], noise: Noise, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    """Noisy copy of a feature dict under the model of the module docstring.

    Spectral amplitudes are drawn as the modulus of the complex measurement (and their
    phase, when present, as its argument); forces, rates and frequencies get Gaussian
    noise. Keys keep their order.

    Raises
    ------
    KeyError
        A phase channel without its amplitude, or a channel without a noise model.
    """
    out: dict[str, np.ndarray] = {}
    for k in sorted(features):
        v = np.asarray(features[k], dtype=np.float64)
        if k.endswith("_rad"):
            partner = amplitude_partner(k)
            if partner not in features:
                raise KeyError(
                    f"phase channel {k!r} is measured with its amplitude {partner!r}, "
                    "which is missing (MODEL.md §7)"
                )
            continue  # drawn with its amplitude
        if _is_spectral_amplitude(k):
            # (…, 4) keeps the leading axes first, as counter-based streams need
            g, n1, n2, dphi = np.moveaxis(rng.standard_normal((*v.shape, 4)), -1, 0)
            sa = noise.amplitude_m
            rot = (1.0 + noise.relative * g) * v * np.exp(1j * noise.phase_rad * dphi)
            x = rot + sa * (n1 + 1j * n2)
            out[k] = np.abs(x)
            ph = phase_partner(k)
            if ph is not None and ph in features:
                phi = np.asarray(features[ph], dtype=np.float64)
                out[ph] = np.angle(np.exp(1j * phi) * x)
                # np.angle gives [−π, π]; the convention is (−π, π]
                out[ph] = np.where(out[ph] <= -np.pi, out[ph] + 2 * np.pi, out[ph])
            continue
        sd = feature_noise_sd(k, v, noise)
        out[k] = v + sd * rng.standard_normal(v.shape)
    return {k: out[k] for k in features}


def with_partners(channels) -> list[str]:
    """``channels`` plus the amplitude of every phase among them (the phase's noise
    depends on it), in order, without duplicates."""
    out = list(dict.fromkeys(channels))
    for c in list(out):
        a = amplitude_partner(c)
        if a is not None and a not in out:
            out.append(a)
    return out
