"""The steric brush fit in the report of a measured map (MODEL.md §13, issue 24).

:func:`steric_sections` adds, for a map read with ``[measured] brush_model = "steric"``:

* per curve (at most :data:`brushmap.studies.measured_report.MAX_CURVES`), the classic
  plot of the brush analysis (Sokolov et al. 2007): ln F against the separation
  h = H − H0 + δ(F) + F/k of the chosen fit, the bins of the curve, each fitted brush's
  exponential A_j exp(−2πh/L_j) (a straight line) and their sum, the validity range
  0.2 L < h < 0.9 L of the longer brush shaded, and the residuals in force below;
* maps of the longer brush's L and N and of the brush count.

The curves are re-read from ``source_file``/``curve_index`` and re-fitted with the
scene stored in the map (the fit is deterministic, so the numbers are the map's).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np

from ..data.output.html import REPORT_DPI, colorbar, pixel_axes
from .report import Figure, Section

__all__ = ["steric_sections"]


def _plt():
    import matplotlib.pyplot as plt  # no backend switch: the caller's stays (figures closed)

    return plt


def _scene_of(ds):
    from ..scene import scene_from_dict

    return scene_from_dict(tomllib.loads(ds.attrs["scene"]), "map scene")


def _curve_figures(ds, pixels, out: Path) -> list[Figure]:
    from ..data.afm import brush_fit as bf
    from ..data.afm.readers import read_curves as load_curves
    from ..forward.steric import steric_amplitude_N

    if not pixels or "scene" not in ds.attrs:
        return []
    scene = _scene_of(ds)
    body = bf.body_from_scene(scene)
    cache: dict[str, list] = {}
    curves = []
    for _, _, path, k, _ in pixels:
        if path not in cache:
            cache[path] = load_curves(Path(path))
        curves.append(next(c for c in cache[path] if c.index == k))
    # the same binning and fit as read (featurise_measured_curves), kept for the plot
    binned, sig, ks = [], [], []
    from ..data.afm import afm_curves as ac

    st = bf.BrushFitSettings()
    for c in curves:
        a = c.segment == (1 if c.modality == "stress-relaxation" else 0)
        h, f = c.height[a], c.force[a]
        base = ac.baseline_from_approach(h, f, 0.3)
        binned.append(bf.bin_curve(h, f - base(h), base.sigma, st.max_points))
        sig.append(base.sigma if base.sigma > 0 else 1.0)
        ks.append(c.spring_constant)
    batch = bf.pack_curves(binned, sig, ks)
    fit = bf.fit_brush_curves(batch, body, st)
    plt = _plt()
    figs = []
    for j, (iy, ix, *_rest) in enumerate(pixels):
        count = fit.values["brush_count"][j]
        if not np.isfinite(count):
            continue
        cnt = int(count)
        th = fit.params[cnt][j]
        H, F, W = batch.height_m[j], batch.force_N[j], batch.weight[j]
        k = batch.spring_constant_N_per_m[j]
        E = math.exp(th[1])
        D = (np.maximum(F, 0.0) / (body.prefactor * E)) ** (2.0 / 3.0)
        sep = H - th[0] + D + F / k
        sub = bf.CurveBatch(H[None], F[None], W[None], batch.noise_N[j : j + 1], np.array([k]))
        fhat = bf._model(th[None], cnt, sub, body, st.edge_width)[0][0]
        sig_b = batch.noise_N[j] / np.sqrt(np.maximum(W, 1.0))
        use = (W > 0) & (F > 3 * sig_b)
        fig, (ax, axr) = plt.subplots(
            2, 1, figsize=(5.2, 4.8), gridspec_kw={"height_ratios": [3, 1]}, sharex=True
        )
        ax.plot(sep[use] * 1e6, np.log(F[use] * 1e9), ".", ms=3, color="0.4", label="bins")
        h_lo = min(float(sep[use].min()), 0.0) if use.any() else 0.0
        h_hi = 1.05 * math.exp(th[2]) if cnt else (float(sep[use].max()) if use.any() else 1e-6)
        hh = np.linspace(h_lo, h_hi, 400)
        total = np.zeros_like(hh)
        for b in range(cnt):
            L = math.exp(th[2 + 2 * b])
            A = float(
                steric_amplitude_N(body.radius_m, math.exp(th[3 + 2 * b]), L, body.temperature_K)
            )
            fb = A * np.exp(-2 * math.pi * hh / L) * (hh < L)
            total += fb
            ax.plot(
                hh * 1e6,
                np.log(np.maximum(fb, 1e-30) * 1e9),
                "--",
                lw=1,
                label=f"brush {b + 1}: L={L * 1e6:.2f} µm, "
                f"N={math.exp(th[3 + 2 * b]) * 1e-12:.3g} µm⁻²",
            )
        if cnt:
            ax.plot(
                hh * 1e6,
                np.log(np.maximum(total, 1e-30) * 1e9),
                "-",
                color="C3",
                lw=1.2,
                label="sum",
            )
            L1 = math.exp(th[2])
            ax.axvspan(
                0.2 * L1 * 1e6, 0.9 * L1 * 1e6, color="C2", alpha=0.08, label="0.2 L < h < 0.9 L"
            )
        if use.any():
            lo = float(np.log(F[use].min() * 1e9)) - 0.5
            ax.set_ylim(lo, float(np.log(F[use].max() * 1e9)) + 0.5)
        ax.set_ylabel("ln(F / nN) [1]", fontsize=8)
        ax.tick_params(labelsize=7)
        flag = fit.flags[j]
        ax.set_title(
            f"pixel ({iy}, {ix}): {cnt} brush(es), body E = {E / 1e3:.3g} kPa\n{flag}", fontsize=8
        )
        ax.legend(fontsize=7)
        axr.plot(sep[W > 0] * 1e6, (F - fhat)[W > 0] * 1e12, ".", ms=2, color="C0")
        axr.axhline(0, color="0.5", lw=0.6)
        axr.set_xlabel("separation h [µm] (h = H − H0 + δ + F/k)", fontsize=8)
        axr.set_ylabel("residual [pN]", fontsize=8)
        axr.tick_params(labelsize=7)
        axr.set_xlim(h_lo * 1e6, h_hi * 1e6)
        fig.tight_layout()
        name = f"steric_y{int(ds['y'].values[iy])}_x{int(ds['x'].values[ix])}.png"
        fig.savefig(out / name, dpi=REPORT_DPI)
        plt.close(fig)
        figs.append(Figure(name, f"ln F against h with the fitted brushes, pixel ({iy}, {ix})"))
    return figs


def _maps(ds, out: Path) -> Figure:
    plt = _plt()
    items = (
        ("steric_brush_length_m", 1e6, "L of the longer brush", "µm"),
        ("steric_brush_density_per_m2", 1e-12, "N of the longer brush", "µm⁻²"),
        ("brush_count", 1.0, "brush count (BIC)", "1"),
    )
    fig, axes = plt.subplots(1, 3, figsize=(10.5, 3.2))
    for ax, (name, scale, title, unit) in zip(axes, items, strict=True):
        v = ds[name].values * scale
        kw = {"vmin": 0, "vmax": 2, "cmap": "viridis"} if name == "brush_count" else {}
        im = ax.imshow(v, origin="lower", **kw)
        ax.set_title(title, fontsize=9)
        pixel_axes(ax)
        cb = colorbar(fig, im, ax, f"{title} [{unit}]", shrink=0.8)
        if name == "brush_count":
            cb.set_ticks([0, 1, 2])
    fig.tight_layout()
    fig.savefig(out / "steric_maps.png", dpi=REPORT_DPI)
    plt.close(fig)
    return Figure("steric_maps.png", "brush length, density and count per pixel")


def steric_sections(ds, out: Path, pixels) -> list[Section]:
    """The steric brush section of a measured map's report (module docstring).

    ``pixels``: (iy, ix, file, curve index, qc flag) of the curves to draw.
    """
    if "brush_count" not in ds:
        return []
    out = Path(out)
    figs = [*_curve_figures(ds, pixels, out), _maps(ds, out)]
    count = ds["brush_count"].values.ravel()
    n = {c: int(np.sum(count == c)) for c in (0, 1, 2)}
    para = (
        "The steric brush fit of each approach (MODEL.md §13): a Hertz body in series with "
        "0, 1 or 2 brushes F = 50 k_B T R N^{3/2} L exp(−2πh/L) and the lever, the count "
        f"chosen by BIC with a margin of 2. Counts: {n[0]} × 0, {n[1]} × 1, {n[2]} × 2; "
        f"{int(np.sum(~np.isfinite(count)))} curves not fitted (see steric_flag).",
    )
    return [Section("steric", "Steric brush fit", para, tuple(figs))]
