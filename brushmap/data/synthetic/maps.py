"""Simulated maps: a grid of cells with spatially coherent cancerous regions.

Recipe (seeded; one ``numpy.random.SeedSequence(seed)`` split into independent
streams for the field, the cell parameters and the feature noise):

1. A smooth Gaussian random field on the ``(y, x)`` grid
   (:func:`smooth_random_field`): white noise filtered in Fourier space so that
   the field has unit variance and the Gaussian correlation function
   ρ(r) = exp(−r² / (2ℓ²)), ℓ = the scene's ``[map] correlation_px``
   (**Decision:** ℓ is the correlation length of the field itself, the lag at
   which ρ falls to e^(−1/2); the smoothing kernel is then a Gaussian of σ = ℓ/√2).
   The noise is drawn on a grid padded by 4ℓ on each axis and cropped, so the
   periodic FFT does not correlate opposite edges. ℓ = 0 is white noise
   (independent pixels).
2. The cancerous pixels are the ``round(f · n_pixels)`` pixels with the largest
   field values, f = ``[map] cancer_fraction`` (a threshold at the (1 − f)
   quantile, exact in count).
3. Cell parameters per pixel from the scene's populations with the label fixed
   (:func:`brushmap.data.synthetic.population.sample_parameters`), features by the scene's
   route (default: auto — steady where valid, exact elsewhere), then the scene's
   feature noise.

The map (:func:`simulate_map`) is an ``xarray.Dataset`` on dims ``(y, x)``:

* one float64 variable per feature (attrs ``units``, ``long_name``, ``role = "feature"``);
* the truth: ``label`` (strings), ``is_cancer`` (int8) and ``true_<name>`` for every
  sampled parameter and the derived ``true_brush_modulus_Pa`` /
  ``true_effective_brush_modulus_Pa`` (``role = "truth"``; the prefix keeps a
  classifier from taking them for features, :func:`brushmap.data.output.schema.feature_names`);
* coordinates ``y``, ``x`` (pixel indices) and, with a pixel size, ``x_m``/``y_m``
  (2-D, as in measured maps);
* global attributes ``kind = "simulated"``, ``scene`` (TOML text,
  :func:`brushmap.scene.scene_to_toml`), ``seed``, ``brushmap_version``,
  ``channels`` (comma-separated feature names), ``route``, ``route_split``
  (cells per route, ``steady=…,exact=…``), ``noisy``,
  ``cancer_fraction``, ``correlation_px``.

Loading the ``scene`` attribute as a scene and simulating with the same shape and
seed gives the same map.
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr

from ..._version import __version__
from ...scene import Scene, SceneError, scene_to_toml
from ..output.schema import CANCER_LABEL, TRUTH_PREFIX, lookup
from .population import features_with_noise, sample_parameters

__all__ = ["MAX_PIXELS", "cancer_mask", "parse_shape", "simulate_map", "smooth_random_field"]

#: Largest map simulate_map accepts (pixels).
MAX_PIXELS = 16_777_216


def parse_shape(text: str, flag: str = "shape") -> tuple[int, int]:
    """Parse ``"NYxNX"`` (e.g. ``"64x64"``: 64 rows along y, 64 columns along x).

    Raises
    ------
    ValueError
        Naming ``flag`` when the text is not two positive integers joined by ``x``
        or the map exceeds :data:`MAX_PIXELS`.
    """
    parts = str(text).strip().lower().replace("×", "x").split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ValueError(f"{flag} {text!r}: expected NYxNX with two positive integers, e.g. 64x64")
    ny, nx = (int(p) for p in parts)
    if ny < 1 or nx < 1:
        raise ValueError(f"{flag} {text!r}: both sizes must be ≥ 1")
    if ny * nx > MAX_PIXELS:
        raise ValueError(f"{flag} {text!r}: {ny * nx} pixels exceed the limit of {MAX_PIXELS}")
    return ny, nx


def smooth_random_field(
    shape: tuple[int, int], correlation_px: float, rng: np.random.Generator
) -> np.ndarray:
    """Unit-variance Gaussian random field with correlation exp(−r²/(2ℓ²)).

    Parameters
    ----------
    shape : (int, int)
        ``(ny, nx)``.
    correlation_px : float
        ℓ in pixels (≥ 0); 0 gives white noise.
    rng : numpy.random.Generator
        Source of the white noise.

    Returns
    -------
    ndarray
        Shape ``shape``, float64. The correlation between pixels a lag r apart is
        exp(−r²/(2ℓ²)) in expectation (up to the padding's truncation, < 1e-3).
    """
    ny, nx = shape
    ell = float(correlation_px)
    if not (math.isfinite(ell) and ell >= 0):
        raise ValueError(f"correlation_px = {correlation_px!r}: expected a finite number ≥ 0")
    if ell == 0:
        return rng.standard_normal(shape)
    pad = int(math.ceil(4 * ell))
    py, px = ny + 2 * pad, nx + 2 * pad
    white = rng.standard_normal((py, px))
    ky = np.fft.fftfreq(py)[:, None]
    kx = np.fft.rfftfreq(px)[None, :]
    # spectrum of exp(-r²/(2ℓ²)) is ∝ exp(-2π²ℓ²k²); the filter is its square root
    filt = np.exp(-(math.pi**2) * ell**2 * (ky**2 + kx**2))
    field = np.fft.irfft2(np.fft.rfft2(white) * filt, s=(py, px))
    # variance of the filtered white noise: mean of |filt|² over the full spectrum
    kyf = np.fft.fftfreq(py)[:, None]
    kxf = np.fft.fftfreq(px)[None, :]
    var = float(np.mean(np.exp(-2 * math.pi**2 * ell**2 * (kyf**2 + kxf**2))))
    return field[pad : pad + ny, pad : pad + nx] / math.sqrt(var)


def cancer_mask(
    shape: tuple[int, int], fraction: float, correlation_px: float, rng: np.random.Generator
) -> np.ndarray:
    """Boolean ``(ny, nx)`` mask: the ``round(fraction · n)`` highest pixels of a smooth field."""
    if not (0.0 <= fraction <= 1.0):
        raise ValueError(f"fraction = {fraction!r}: expected a number in [0, 1]")
    field = smooth_random_field(shape, correlation_px, rng)
    n = field.size
    k = int(round(fraction * n))
    mask = np.zeros(n, dtype=bool)
    if k:
        order = np.argsort(field.ravel(), kind="stable")
        mask[order[n - k :]] = True
    return mask.reshape(shape)


def _classes(scene: Scene) -> tuple[str, str]:
    """(background, cancer) labels of the scene's populations."""
    labels = [p.label for p in scene.populations]
    if not labels:
        raise SceneError(f"{scene.source}: scene {scene.name!r} has no [population.*] tables")
    if CANCER_LABEL not in labels or len(labels) != 2:
        raise SceneError(
            f"{scene.source}: a map needs two populations, [population.{CANCER_LABEL}] and "
            f"one background class; scene {scene.name!r} has {', '.join(labels)}"
        )
    return next(lab for lab in labels if lab != CANCER_LABEL), CANCER_LABEL


def _long_name(name: str) -> str:
    f = lookup(name)
    return f.description if f is not None and f.description else name


def simulate_map(
    scene: Scene,
    shape: tuple[int, int],
    seed: int,
    *,
    noisy: bool = True,
    route: str = "auto",
    pixel_size_m: float | None = None,
    progress=None,
    runner=None,
) -> xr.Dataset:
    """Simulate a map of cells with coherent cancerous regions (module docstring).

    Parameters
    ----------
    scene : Scene
        With two populations, ``cancer`` and a background class, and ``[map]``
        ``cancer_fraction`` / ``correlation_px``.
    shape : (int, int)
        ``(ny, nx)``, each ≥ 1.
    seed : int
        Seed (0 ≤ seed < 2**63).
    noisy : bool
        Add the scene's feature noise.
    route : str
        Solver route of the dynamic features (``auto``: steady where valid, exact
        elsewhere; the split is in the ``route_split`` attribute).
    pixel_size_m : float, optional
        Pixel spacing; adds ``x_m``/``y_m`` coordinates.
    progress : callable, optional
        ``progress(chunks, total)`` wraps the feature chunks (a progress bar).

    Returns
    -------
    xarray.Dataset
        The map.
    """
    ny, nx = (int(v) for v in shape)
    if ny < 1 or nx < 1 or ny * nx > MAX_PIXELS:
        raise ValueError(f"shape = {shape!r}: expected two sizes ≥ 1, at most {MAX_PIXELS} pixels")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= seed < 2**63:
        raise ValueError(f"seed = {seed!r}: expected a whole number in [0, 2**63)")
    if pixel_size_m is not None and not (math.isfinite(pixel_size_m) and pixel_size_m > 0):
        raise ValueError(f"pixel_size_m = {pixel_size_m!r}: expected a positive length in m")
    background, cancer = _classes(scene)
    rng_field, rng_par, rng_noise = (
        np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(3)
    )
    mask = cancer_mask((ny, nx), scene.map_cancer_fraction, scene.map_correlation_px, rng_field)
    labels = np.where(mask.ravel(), cancer, background).astype(object)
    params = sample_parameters(scene, ny * nx, rng_par, labels=labels)
    table = features_with_noise(
        scene,
        params,
        rng_noise,
        noisy=noisy,
        route=route,
        progress=progress,
        src="map",
        runner=runner,
    )
    from ..afm.brush_fit import brush_channels

    features = [*scene.features, *brush_channels(scene)]
    dims = ("y", "x")
    data_vars: dict[str, xr.Variable] = {}
    for name in features:
        data_vars[name] = xr.Variable(
            dims,
            table[name].to_numpy(np.float64).reshape(ny, nx),
            {"units": lookup(name).unit, "long_name": _long_name(name), "role": "feature"},
        )
    data_vars["label"] = xr.Variable(
        dims, labels.reshape(ny, nx), {"long_name": "class label", "role": "truth"}
    )
    data_vars["is_cancer"] = xr.Variable(
        dims,
        mask.astype(np.int8),
        {"units": "1", "long_name": "1 for a cancerous cell", "role": "truth"},
    )
    for name in ("indentation_fraction", "admissible"):  # MODEL.md §11: a flag, not truth
        if name in table:
            data_vars[name] = xr.Variable(
                dims,
                table[name].to_numpy().reshape(ny, nx),
                {"units": "1", "long_name": lookup(name).description, "role": "diagnostic"},
            )
    skip = ("cell_id", "label", "indentation_fraction", "admissible", *features)
    truth = [c for c in table.columns if c not in skip]
    for name in truth:
        data_vars[TRUTH_PREFIX + name] = xr.Variable(
            dims,
            table[name].to_numpy(np.float64).reshape(ny, nx),
            {"units": lookup(name).unit, "long_name": "true " + _long_name(name), "role": "truth"},
        )
    coords: dict[str, tuple] = {
        "y": ("y", np.arange(ny, dtype=np.int64), {"long_name": "pixel index along y"}),
        "x": ("x", np.arange(nx, dtype=np.int64), {"long_name": "pixel index along x"}),
    }
    if pixel_size_m is not None:
        yy, xx = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
        coords["x_m"] = (dims, xx * float(pixel_size_m), {"units": "m"})
        coords["y_m"] = (dims, yy * float(pixel_size_m), {"units": "m"})
    attrs = {
        "kind": "simulated",
        "scene": scene_to_toml(scene),
        "seed": int(seed),
        "brushmap_version": __version__,
        "channels": ",".join(features),
        "route": route,
        "route_split": ",".join(f"{k}={v}" for k, v in table.attrs["route_split"].items()),
        "noisy": int(bool(noisy)),
        "cancer_fraction": float(scene.map_cancer_fraction),
        "correlation_px": float(scene.map_correlation_px),
    }
    return xr.Dataset(data_vars, coords=coords, attrs=attrs)
