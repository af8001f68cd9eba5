"""The report of a measured map: every curve with its fit and residuals (issue 13 §6).

For a measured map (``brushmap read``), :func:`measured_sections` re-reads the AFM files
named in ``source_file``/``curve_index`` and draws, per pixel, what the channels were
read from, the way nanite and PyJibe show fits — the data, the fitted model, and the
residual below it:

* force–distance approach: force against the deflection-corrected indentation from the
  contact point, the contact fit F = A δ^1.5 (the Hertz law whose free contact height
  placed the contact point, :func:`brushmap.data.afm.afm_curves.contact_point_index`), and
  the point where ``qs_force_N`` was read (δ*, the scene's indentation); with a tip in
  the scene (``[contact]`` sphere, cone or pyramid) the tip law's fit instead
  (:mod:`brushmap.data.afm.hertz_fit`: E ± se, R², the runs test of its residual), its
  residual below in nN;
* constant-force hold (creep): the indentation against time with its exponential fit;
* stress-relaxation hold: the hold force with the Eq. 17–18 fit and the best of the
  relaxation models (:mod:`brushmap.data.afm.relaxation_models`) on the loading history;
* microrheology segments: the deflection of every modulation segment with the
  demodulation's sine-plus-drift fit (:func:`brushmap.data.afm.microrheology.demodulate`).

With a tip, a section of moduli: the map of ``youngs_modulus_Pa`` (and a table of E ± se,
R², runs z and ``hertz_qc_flag`` per pixel), and for a microrheology map E′(f) and E″(f)
of every pixel with their error bars (MODEL.md §10, :mod:`brushmap.data.afm.modulation_moduli`).
Every axis carries its unit.

Plus maps of ``qc_flag`` and ``in_domain`` and the scene's provenance (the scene file's
text, whose comments say where each value came from). At most :data:`MAX_CURVES`
pixels are drawn (the first ones in row-major order); the report says how many.
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np
import pandas as pd

from ..data.output.html import REPORT_DPI, colorbar, pixel_axes
from .report import Figure, Section

__all__ = ["MAX_CURVES", "drawn_sentence", "measured_sections"]

#: Pixels drawn with their curves (a map of thousands of curves would not be read).
MAX_CURVES = 16


def _plt():
    import matplotlib.pyplot as plt

    return plt


def _pixels(ds) -> list[tuple[int, int, str, int, str]]:
    """(iy, ix, file, curve index, qc flag) of every pixel that holds a curve."""
    out = []
    files, idx, flags = ds["source_file"].values, ds["curve_index"].values, ds["qc_flag"].values
    for iy in range(files.shape[0]):
        for ix in range(files.shape[1]):
            if files[iy, ix] and int(idx[iy, ix]) >= 0:
                out.append((iy, ix, str(files[iy, ix]), int(idx[iy, ix]), str(flags[iy, ix])))
    return out


def _unit(label: str) -> str:
    """The ``[unit]`` part of an axis label ("" if none)."""
    return label[label.rfind("[") :] if "[" in label else ""


def _fit_panels(ax_top, ax_res, x, y, fit, xlabel: str, ylabel: str, title: str) -> None:
    ax_top.plot(x, y, ".", ms=1.5, color="0.4", label="data")
    ax_top.plot(x, fit, "-", color="C3", lw=1.2, label="fit")
    ax_top.set_ylabel(ylabel, fontsize=8)
    ax_top.set_title(title, fontsize=8)
    ax_top.tick_params(labelbottom=False, labelsize=7)
    ax_res.plot(x, y - fit, ".", ms=1.0, color="C0")
    ax_res.axhline(0, color="0.5", lw=0.6)
    ax_res.set_xlabel(xlabel, fontsize=8)
    ax_res.set_ylabel(f"residual {_unit(ylabel)}".strip(), fontsize=8)
    ax_res.tick_params(labelsize=7)


def scene_law(ds):
    """The tip law and §11 limit of the scene a map was read with (``attrs["scene"]``).

    ``(None, limit of the default cell)`` without a scene or with a column contact.
    """
    from ..data.afm.measured import tip_and_limit
    from ..scene import SceneError, loads_scene

    text = ds.attrs.get("scene")
    scene = None
    if text:
        try:
            scene = loads_scene(str(text), "<map attrs scene>")
        except (SceneError, ValueError):
            scene = None
    return tip_and_limit(scene)


def _hertz_title(fit, flag: str) -> str:
    return (
        f"approach ({flag})\n{fit.shape} fit: E = {fit.youngs_modulus_Pa:.4g} "
        f"± {fit.youngs_modulus_se_Pa:.2g} Pa, R² {fit.r2:.3f}, runs z {fit.runs_z:.1f}"
    )


def _approach_panel(ax_top, ax_res, tr, flag: str) -> None:
    """The approach with the tip law's fit (with a tip) or the contact point's fit."""
    fit = tr.get("hertz")
    if fit is not None:
        d, f, model = fit.indentation_m, fit.force_N, fit.fitted_N
        title = _hertz_title(fit, flag)
    else:
        d, f, a = tr["indentation_m"], tr["force_N"], tr["hertz_amplitude"]
        model = a * np.clip(d, 0, None) ** 1.5
        title = f"approach ({flag})\ncontact fit F = A δ^1.5"
    scale, unit = (1e6, "µm") if np.nanmax(np.abs(d)) > 5e-6 else (1e9, "nm")
    _fit_panels(
        ax_top,
        ax_res,
        d * scale,
        f * 1e9,
        model * 1e9,
        f"indentation [{unit}]",
        "force [nN]",
        title,
    )
    # the free travel before the contact can be many times the indentation: show at most
    # as much of it as there is indentation
    d_max = float(np.nanmax(d))
    if d_max > 0 and np.nanmin(d) < -d_max:
        for ax in (ax_top, ax_res):
            ax.set_xlim(-d_max * scale, d_max * scale * 1.05)


def _approach_figures(ds, pixels, out: Path, qs_m: float | None) -> list[Figure]:
    from ..data.afm.measured import featurise_curve
    from ..data.afm.readers import read_curves as load_curves

    law, limit = scene_law(ds)
    plt = _plt()
    cache: dict[str, list] = {}
    figs = []
    for iy, ix, path, k, flag in pixels:
        if path not in cache:
            cache[path] = load_curves(Path(path))
        curve = next(c for c in cache[path] if c.index == k)
        cf = featurise_curve(curve, qs_m, law, limit)
        tr = cf.trace
        name = f"curve_y{int(ds['y'].values[iy])}_x{int(ds['x'].values[ix])}.png"
        if "indentation_m" not in tr:
            continue
        has_hold = "hold_force_N" in tr or "creep" in tr
        # approach above the hold (one column: readable at the report's figure width)
        rows = 4 if has_hold else 2
        fig, grid = plt.subplots(
            rows,
            1,
            figsize=(5.2, 8.4 if has_hold else 4.6),
            gridspec_kw={"height_ratios": [3, 1] * (rows // 2)},
            squeeze=False,
            layout="constrained",  # per-row spacing: a two-line title does not pad every row
        )
        # axes[row, col] as before: col 0 the approach, col 1 the hold
        axes = np.array([[grid[0, 0], grid[2 % rows, 0]], [grid[1, 0], grid[3 % rows, 0]]])
        _approach_panel(axes[0, 0], axes[1, 0], tr, flag)
        if qs_m is not None and np.isfinite(cf.values.get("qs_force_N", np.nan)):
            d_ref = tr["hertz"].indentation_m if tr.get("hertz") else tr["indentation_m"]
            scale = 1e6 if np.nanmax(np.abs(d_ref)) > 5e-6 else 1e9
            axes[0, 0].plot(
                [qs_m * scale],
                [cf.values["qs_force_N"] * 1e9],
                "o",
                color="C2",
                label="qs_force_N at δ*",
            )
        axes[0, 0].legend(fontsize=7)
        if "creep" in tr:
            cr = tr["creep"]
            t, dh = cr.time_s, cr.indentation_m
            if cr.exponential is not None:
                d0, dinf, rate = cr.exponential
                fit_c = dinf + (d0 - dinf) * np.exp(-rate * t)
                title = f"constant-force hold: creep τ = {1 / rate:.3g} s"
            else:
                fit_c, title = np.full_like(dh, np.nan), "constant-force hold (no fit)"
            _fit_panels(
                axes[0, 1],
                axes[1, 1],
                t,
                dh * 1e9,
                fit_c * 1e9,
                "time in hold [s]",
                "indentation [nm]",
                title,
            )
        elif has_hold:
            t, fh = tr["hold_time_s"], tr["hold_force_N"]
            if "decay" in tr:
                f0, finf, rate = tr["decay"]
                fit_h = finf + (f0 - finf) * np.exp(-rate * t)
            else:
                fit_h = np.full_like(fh, np.nan)
            # the title names what is drawn (the Eq. 17 exponential); the BIC winner of the
            # relaxation models is named as such, its fit is not drawn here
            title = "hold: Eq. 17 fit F∞ + (F₀ − F∞) e^(−βt)"
            comp = tr.get("comparison")
            if comp is not None:
                title += f"\nBIC-best relaxation model (not drawn): {comp.best}"
            _fit_panels(
                axes[0, 1],
                axes[1, 1],
                t,
                fh * 1e9,
                fit_h * 1e9,
                "time in hold [s]",
                "force [nN]",
                title,
            )
        fig.savefig(out / name, dpi=REPORT_DPI)
        plt.close(fig)
        figs.append(Figure(name, f"pixel (y={ds['y'].values[iy]}, x={ds['x'].values[ix]})"))
    return figs


def _modulation_figures(ds, pixels, out: Path) -> list[Figure]:
    from ..data.afm.jpk_archive import read_archive
    from ..data.afm.microrheology import EXCITATION_CHANNELS, demodulate

    plt = _plt()
    figs = []
    cache: dict[str, list] = {}
    for iy, ix, path, k, flag in pixels:
        if path not in cache:
            cache[path] = read_archive(Path(path))
        curve = next(c for c in cache[path] if c.index == k)
        mods = [s for s in curve.segments if s.style == "modulation"]
        if not mods:
            continue
        # three segments per row, each a fit panel over its residual: readable at the
        # report's 520 px figure width
        ncol = min(3, len(mods))
        nrow = -(-len(mods) // ncol)
        fig, grid = plt.subplots(
            2 * nrow,
            ncol,
            figsize=(3.4 * ncol, 3.3 * nrow),
            gridspec_kw={"height_ratios": [3, 1] * nrow},
            squeeze=False,
            layout="constrained",
        )
        for j in range(len(mods), nrow * ncol):
            grid[2 * (j // ncol), j % ncol].set_visible(False)
            grid[2 * (j // ncol) + 1, j % ncol].set_visible(False)
        for j, seg in enumerate(mods):
            axes = grid[2 * (j // ncol) : 2 * (j // ncol) + 2, [j % ncol]]
            ch = next(c for c in EXCITATION_CHANNELS if c in seg.channels)
            f = seg.setting("frequency")
            defl = seg.values("vDeflection", "distance")
            dm = demodulate(seg.time_s, seg.channels[ch], defl, f)
            n = dm.n_samples
            t = seg.time_s[:n] - seg.time_s[0]
            _fit_panels(
                axes[0, 0],
                axes[1, 0],
                t,
                defl[:n] * 1e9,
                dm.fitted_deflection_m * 1e9,
                "time [s]",
                "deflection [nm]",
                f"{f:g} Hz: {dm.amplitude_m * 1e9:.2f} nm, {float(dm.phase_rad):.2f} rad",
            )
        fig.suptitle(f"pixel (y={ds['y'].values[iy]}, x={ds['x'].values[ix]}), {flag}", fontsize=9)
        name = f"modulation_y{int(ds['y'].values[iy])}_x{int(ds['x'].values[ix])}.png"
        fig.savefig(out / name, dpi=REPORT_DPI)
        plt.close(fig)
        figs.append(Figure(name, f"modulation segments and their fits, pixel ({iy}, {ix})"))
    return figs


def _flag_maps(ds, out: Path) -> Figure:
    plt = _plt()
    names = ["qc_flag"] + (["in_domain"] if "in_domain" in ds else [])
    fig, axes = plt.subplots(1, len(names), figsize=(5.0 * len(names), 3.4), squeeze=False)
    flags = ds["qc_flag"].values.astype(str)
    cats = sorted(set(flags.ravel()))
    codes = np.vectorize(cats.index)(flags)
    im = axes[0, 0].imshow(codes, cmap="tab10", vmin=0, vmax=9, origin="lower")
    axes[0, 0].set_title("qc_flag", fontsize=9)
    for ax in axes[0]:
        pixel_axes(ax)
    handles = [plt.Rectangle((0, 0), 1, 1, color=im.cmap(im.norm(i))) for i in range(len(cats))]
    axes[0, 0].legend(handles, cats, fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1))
    if "in_domain" in ds:
        axes[0, 1].imshow(ds["in_domain"].values, cmap="RdYlGn", vmin=0, vmax=1, origin="lower")
        axes[0, 1].set_title("in_domain (green: inside the model's domain)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "flags.png", dpi=REPORT_DPI)
    plt.close(fig)
    # the caption says what is drawn: in_domain only where the map has it
    return Figure("flags.png", " and ".join(names) + " per pixel")


#: figure-name prefix → what such a figure draws (the sentence above the curves)
_DRAWN = (
    ("curve", "the approach (and the hold, where there is one) of {n}"),
    ("approach", "the approach of {n}"),
    ("modulation", "the modulation segments of {n}"),
)


def drawn_sentence(figs, n_shown: int) -> str:
    """What the curves section draws, counted from its figures (issue 22 §5: never "the
    first 16 are drawn" where 4 are, never "the first 1 are drawn" over no figure).

    The figures are named ``<kind>_y<y>_x<x>.png``; each kind is counted on its own
    (a microrheology map draws the approach of fewer pixels than their modulations)."""
    counts = {k: sum(f.path.startswith(k + "_") for f in figs) for k, _ in _DRAWN}
    parts = [what.format(n=counts[k]) for k, what in _DRAWN if counts[k]]
    if not parts:
        return (
            f"none of the first {n_shown} is drawn (no contact part to draw; "
            "their qc_flag says why)."
        )
    missing = any(0 < counts[k] < n_shown for k in ("curve", "modulation"))
    return (
        f"of the first {n_shown} (row-major order) these are drawn with the fits their "
        "channels were read from (data grey, fit red, residual blue): "
        + ", ".join(parts)
        + (" (the others have no contact part to draw; their qc_flag says why)" if missing else "")
        + "."
    )


def measured_sections(ds, out: Path) -> list[Section]:
    """Sections of a measured map's report: curves with fits, flag maps, provenance."""
    out = Path(out)
    pixels = _pixels(ds)
    shown = pixels[:MAX_CURVES]
    qs = ds.attrs.get("qs_force_reference", "")
    qs_m = None
    if "qs_indentation_m" in ds and np.isfinite(ds["qs_indentation_m"].values).any():
        qs_m = float(np.nanmedian(ds["qs_indentation_m"].values))
    modulated = "modulation_frequencies_Hz" in ds.attrs
    figs = (
        _modulation_figures(ds, shown, out)
        if modulated
        else _approach_figures(ds, shown, out, qs_m)
    )
    if modulated:
        figs = _approach_figures_microrheology(ds, shown, out, qs_m) + figs
    para = [
        f"{len(pixels)} curves; " + drawn_sentence(figs, len(shown)) + " qs_force_N: "
        f"{html.escape(qs or 'not defined')}.",
    ]
    if ds.attrs.get("undefined_channels"):
        para.append("Not defined: " + html.escape(ds.attrs["undefined_channels"]) + ".")
    sections = [Section("curves", "Curves and fits", tuple(para), tuple(figs))]
    moduli = _moduli_section(ds, out)
    if moduli is not None:
        sections.append(moduli)
    flags = (
        pd.Series(ds["qc_flag"].values.ravel())
        .value_counts()
        .rename_axis("qc_flag")
        .reset_index(name="pixels")
    )
    sections.append(
        Section(
            "flags",
            "Quality and domain",
            (
                "Curves that could not be processed have NaN channels and a flag saying why; "
                "in_domain = 0 marks pixels outside the model's domain (no index is drawn).",
            ),
            (_flag_maps(ds, out),),
            tables=(("flags", flags),),
        )
    )
    if "brush_count" in ds:  # the steric brush fit (MODEL.md §13)
        from .steric_report import steric_sections

        sections += steric_sections(ds, out, shown)
    prov = ds.attrs.get("scene_text") or ds.attrs.get("scene")
    if prov:
        sections.append(
            Section(
                "provenance",
                "Scene and provenance",
                (
                    "The scene this map was read with; its comments say which value came from "
                    "the file, the options or the base scene.",
                ),
                preformatted=str(prov),
            )
        )
    return sections


def _approach_figures_microrheology(ds, pixels, out: Path, qs_m) -> list[Figure]:
    """The approach of a microrheology curve, through the force-map featurisation."""
    from ..data.afm.jpk_archive import read_archive
    from ..data.afm.microrheology import EXCITATION_CHANNELS, _approach_features

    law, limit = scene_law(ds)
    plt = _plt()
    figs = []
    cache: dict[str, list] = {}
    for iy, ix, path, k, flag in pixels[:4]:
        if path not in cache:
            cache[path] = read_archive(Path(path))
        curve = next(c for c in cache[path] if c.index == k)
        ch = next(c for c in EXCITATION_CHANNELS if c in curve.segments[0].channels)
        cf = _approach_features(curve, 0, ch, qs_m, law, limit)
        tr = cf.trace
        if "indentation_m" not in tr:
            continue
        fig, axes = plt.subplots(2, 1, figsize=(5.2, 4.6), gridspec_kw={"height_ratios": [3, 1]})
        _approach_panel(axes[0], axes[1], tr, flag)
        if qs_m is not None and np.isfinite(cf.values.get("qs_force_N", np.nan)):
            axes[0].plot([qs_m * 1e9], [cf.values["qs_force_N"] * 1e9], "o", color="C2")
        fig.tight_layout()
        name = f"approach_y{int(ds['y'].values[iy])}_x{int(ds['x'].values[ix])}.png"
        fig.savefig(out / name, dpi=REPORT_DPI)
        plt.close(fig)
        figs.append(Figure(name, f"approach, pixel ({iy}, {ix})"))
    return figs


def _grid_extent(ds):
    """imshow extent in grid indices (x, y coordinates of the map)."""
    x, y = ds["x"].values, ds["y"].values
    return (-0.5, x.size - 0.5, -0.5, y.size - 0.5), x, y


def _modulus_map(ds, out: Path) -> Figure:
    plt = _plt()
    e = ds["youngs_modulus_Pa"].values
    fig, ax = plt.subplots(figsize=(5.2, 3.8))
    extent, x, y = _grid_extent(ds)
    kpa = bool(np.nanmedian(e) >= 1e3) if np.isfinite(e).any() else False
    scale, unit = (1e-3, "kPa") if kpa else (1.0, "Pa")
    im = ax.imshow(e * scale, origin="lower", cmap="viridis", extent=extent, aspect="auto")
    colorbar(fig, im, ax, f"Young's modulus E [{unit}]")
    ax.set_xticks(range(x.size), [str(v) for v in x], fontsize=7)
    ax.set_yticks(range(y.size), [str(v) for v in y], fontsize=7)
    ax.set_xlabel("x [grid index]", fontsize=8)
    ax.set_ylabel("y [grid index]", fontsize=8)
    ax.set_title(str(ds.attrs.get("hertz_tip", "")), fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "youngs_modulus.png", dpi=REPORT_DPI)
    plt.close(fig)
    return Figure("youngs_modulus.png", "Young's modulus per pixel (tip law's fit of the approach)")


def _spectrum_table(ds, n_freq: int) -> tuple[pd.DataFrame, str]:
    """Per pixel: the spectrum comparison of ``read`` (SLS against the power law with a
    Newtonian term on E′(f), E″(f); :mod:`brushmap.data.afm.spectrum_models`) and the
    power law's parameters, with a sentence that counts the winners."""
    shape = ds["spectrum_best_model"].shape

    def col(name):
        return ds[name].values.ravel() if name in ds else np.full(int(np.prod(shape)), np.nan)

    best = ds["spectrum_best_model"].values.ravel().astype(str)
    dbic = col("spectrum_bic_sls") - col("spectrum_bic_power_law")
    rows = {
        "y": np.broadcast_to(ds["y"].values[:, None], shape).ravel(),
        "x": np.broadcast_to(ds["x"].values[None, :], shape).ravel(),
        "best (BIC)": best,
        "BIC SLS − power law": dbic,
        "χ²/dof SLS": col("spectrum_chi2_per_dof_sls"),
        "χ²/dof power law": col("spectrum_chi2_per_dof_power_law"),
        "E₀ [Pa]": col("spectrum_power_law_modulus_Pa"),
        "β [1]": col("spectrum_power_law_exponent"),
        "β se [1]": col("spectrum_power_law_exponent_se"),
        "μ [Pa s]": col("spectrum_newtonian_viscosity_Pa_s"),
    }
    compared = best != ""
    n_pl = int((best == "power_law").sum())
    med = {}
    for k in ("E₀ [Pa]", "β [1]", "μ [Pa s]", "χ²/dof SLS", "χ²/dof power law"):
        v = np.asarray(rows[k], dtype=float)[compared]
        med[k] = float(np.median(v[np.isfinite(v)])) if np.isfinite(v).any() else np.nan
    text = (
        f"Spectrum models (MODEL.md §12): on each pixel's E′(f), E″(f) at {n_freq} "
        "frequencies the SLS (e₀, e₁, α) and the power law E₀Γ(1−β)(iωt₀)^β + iωμ "
        "(t₀ = 1 s) are fitted by weighted least squares and compared by BIC (3 parameters "
        f"each): the power law is preferred in <b>{n_pl} of {int(compared.sum())}</b> "
        f"pixels; median χ²/dof {med['χ²/dof SLS']:.3g} (SLS) against "
        f"{med['χ²/dof power law']:.3g} (power law); median E₀ = {med['E₀ [Pa]']:.3g} Pa, "
        f"β = {med['β [1]']:.3g}, μ = {med['μ [Pa s]']:.3g} Pa s."
    )
    return pd.DataFrame(rows), text


def _moduli_vs_frequency(ds, out: Path, freqs) -> list[Figure]:
    from ..fields import frequency_tag

    plt = _plt()
    n_pix = ds.sizes["y"] * ds.sizes["x"]
    figs = []
    titles = {
        "storage": "storage modulus E′, every pixel ± se",
        "loss": "loss modulus E″ (drag-corrected), every pixel ± se",
    }
    for name, sym in (("storage", "E′"), ("loss", "E″")):
        fig, ax = plt.subplots(figsize=(5.2, 3.8))
        vals = np.column_stack(
            [ds[f"{name}_modulus_{frequency_tag(f)}_Pa"].values.ravel() for f in freqs]
        )
        errs = np.column_stack(
            [ds[f"{name}_modulus_{frequency_tag(f)}_se_Pa"].values.ravel() for f in freqs]
        )
        for p in range(n_pix):
            ax.errorbar(
                freqs,
                vals[p],
                yerr=errs[p],
                fmt="o-",
                ms=2.5,
                lw=0.6,
                capsize=1.5,
                color=plt.cm.viridis(p / max(n_pix - 1, 1)),
                alpha=0.8,
            )
        ax.plot(freqs, np.nanmedian(vals, axis=0), "k-", lw=2, label="median over pixels")
        ax.set_xscale("log")
        if np.all(vals[np.isfinite(vals)] > 0):
            ax.set_yscale("log")
        ax.set_xlabel("modulation frequency f [Hz]", fontsize=8)
        ax.set_ylabel(f"{sym}(f) [Pa]", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7)
        ax.set_title(titles[name], fontsize=8)
        fig.tight_layout()
        fig.savefig(out / f"{name}_modulus_frequency.png", dpi=REPORT_DPI)
        plt.close(fig)
        figs.append(
            Figure(
                f"{name}_modulus_frequency.png",
                f"Young's {sym}(f) per pixel (linearised about the operating indentation, "
                "MODEL.md §10); error bars: lock-in standard errors",
            )
        )
    return figs


def _moduli_section(ds, out: Path) -> Section | None:
    """Young's modulus map and table; E′(f), E″(f) of a microrheology map (with a tip)."""
    from ..fields import frequency_tag

    if "youngs_modulus_Pa" not in ds:
        return None
    figs = [_modulus_map(ds, out)]
    para = [
        "Young's modulus of each approach by the scene's tip law: "
        + html.escape(str(ds.attrs.get("hertz_model", "")))
        + ". hertz_qc_flag = systematic_residuals marks a fit whose residual is "
        "systematic (runs test of its 40 block means, z &lt; −3); its standard errors "
        "then understate the uncertainty. Curves indenting beyond "
        f"{float(ds.attrs.get('indentation_limit_m', np.nan)) * 1e6:.3g} µm "
        "(max_indentation_fraction of l_b + l_v, MODEL.md §11) carry "
        "indentation_exceeds_model in qc_flag.",
    ]
    rows = {
        "y": np.broadcast_to(ds["y"].values[:, None], ds["youngs_modulus_Pa"].shape).ravel(),
        "x": np.broadcast_to(ds["x"].values[None, :], ds["youngs_modulus_Pa"].shape).ravel(),
        "E [Pa]": ds["youngs_modulus_Pa"].values.ravel(),
        "se [Pa]": ds["youngs_modulus_se_Pa"].values.ravel(),
        "R²": ds["hertz_r2"].values.ravel(),
        "runs z": ds["hertz_residual_runs_z"].values.ravel(),
        "systematic [pN]": ds["hertz_residual_systematic_N"].values.ravel() * 1e12,
        "hertz_qc_flag": ds["hertz_qc_flag"].values.ravel(),
    }
    tables = [("Young's modulus per curve", pd.DataFrame(rows))]
    freqs = [
        float(f)
        for f in np.atleast_1d(ds.attrs.get("modulation_frequencies_Hz", []))
        if f"storage_modulus_{frequency_tag(float(f))}_Pa" in ds
    ]
    if freqs:
        figs += _moduli_vs_frequency(ds, out, freqs)
        med = {
            "f [Hz]": freqs,
            "E′ median [Pa]": [
                np.nanmedian(ds[f"storage_modulus_{frequency_tag(f)}_Pa"].values) for f in freqs
            ],
            "E″ median [Pa]": [
                np.nanmedian(ds[f"loss_modulus_{frequency_tag(f)}_Pa"].values) for f in freqs
            ],
            "se median [Pa]": [
                np.nanmedian(ds[f"storage_modulus_{frequency_tag(f)}_se_Pa"].values) for f in freqs
            ],
            "δ₀ median [nm]": [
                np.nanmedian(ds[f"operating_indentation_{frequency_tag(f)}_m"].values) * 1e9
                for f in freqs
            ],
        }
        tables.append(("E′, E″ per frequency (median over pixels)", pd.DataFrame(med)))
        para.append(
            "E′ and E″: (F*/δ* − iωb z*/δ*) divided by the tip's linearised stiffness "
            "factor at the modulation's operating indentation δ₀; drag b = "
            f"{float(ds.attrs.get('drag_N_s_per_m', np.nan)):.3g} N s/m (source: "
            + html.escape(str(ds.attrs.get("drag_source", "")))
            + ")."
        )
    if freqs and "spectrum_best_model" in ds:
        tab, text = _spectrum_table(ds, len(freqs))
        tables.append(("Spectrum models per pixel: the SLS against the power law", tab))
        para.append(text)
    return Section(
        "moduli",
        "Young's modulus and viscoelastic moduli",
        tuple(para),
        tuple(figs),
        tables=tuple(tables),
    )
