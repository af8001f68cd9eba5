"""Posterior report: per-cell PNG figures and one HTML index page.

Per cell: posterior pairs of the brush parameters (log λE_b, log l_b, log C,
log k_b), prior versus posterior of every quantity, and the posterior predictive
check of every observed channel — its 90 % predictive band against the measured
value (:mod:`brushmap.inference.ppc`): for a scene with several frequencies (a sweep,
a measured microrheology protocol) amplitude and phase against frequency with their
bands, and for every channel its PIT (the fraction of predictive draws below the
measurement) against the 5–95 % band. For a map: PNG maps of the posterior mean and
the HDI width of ``effective_brush_modulus_Pa`` and of the glassy series modulus. The
index page says which series-strain law the scene used and what the data inform
(the median contraction per quantity), which channels entered the likelihood, the
posterior predictive check per channel, the diagnostics, and links to every cell's
figures.
"""

from __future__ import annotations

import html
import re
from pathlib import Path

import numpy as np

from ..data.output.html import REPORT_DPI, colorbar, pixel_axes, si_scale
from ..data.output.io import atomic_path
from .posterior import INFORMED_CONTRACTION
from .ppc import PPC_PROB, circular_offsets, ppc_table

__all__ = ["write_report"]

MAX_CELL_FIGURES = 200
_PAIRS = (
    "effective_brush_modulus_Pa",
    "brush_length_m",
    "brush_density_per_m2",
    "brush_stiffness_N_per_m",
)
_FREQ = re.compile(r"^hf_(amplitude|phase)_([0-9p.e+-]+)Hz_(m|rad)$")


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=REPORT_DPI)


def _unit(q: str) -> str:
    """The unit of quantity or channel ``q`` from the field registry ("1" if unitless)."""
    from ..fields import lookup

    try:
        return lookup(q).unit or "1"
    except (KeyError, ValueError):
        return "1"


def _log_label(q: str) -> str:
    """Axis label of ``log10`` of ``q``: the bracket holds the unit of ``q`` itself
    (Decision: a log axis says the unit its values are the logarithm of)."""
    return f"log10 {q} [{_unit(q)}]"


def _cell_figures(idata, i: int, cid, out: Path, likelihood=()) -> list[str]:
    import matplotlib.pyplot as plt

    post, prior = idata.posterior, idata.prior
    names = []
    # pairs: histograms (no density axis: its numbers say nothing) on the diagonal
    k = len(_PAIRS)
    fig, ax = plt.subplots(k, k, figsize=(8.5, 8.5))
    for a, qa in enumerate(_PAIRS):
        xa = np.log10(post[qa].isel(cell=i).values.ravel())
        for b, qb in enumerate(_PAIRS):
            axx = ax[a, b]
            if a == b:
                axx.hist(
                    np.log10(prior[qb].values.ravel()), 40, density=True, alpha=0.4, color="grey"
                )
                axx.hist(xa, 40, density=True, alpha=0.7)
                axx.set_yticks([])
            elif a > b:
                axx.plot(np.log10(post[qb].isel(cell=i).values.ravel()), xa, ".", ms=1, alpha=0.3)
            else:
                axx.axis("off")
            if a == k - 1:
                axx.set_xlabel(_log_label(qb), fontsize=7)
            else:
                axx.tick_params(labelbottom=False)
            if b == 0 and a > 0:
                axx.set_ylabel(_log_label(qa), fontsize=7)
            elif a != b:  # the row's quantity, labelled in its first panel (same range)
                axx.tick_params(labelleft=False)
            axx.tick_params(labelsize=7)
    fig.suptitle(f"cell {cid}: posterior pairs (grey: prior)", fontsize=10)
    fig.tight_layout()
    n1 = f"cell_{i:05d}_pairs.png"
    _save(fig, out / n1)
    plt.close(fig)
    names.append(n1)
    # prior vs posterior: four panels a row at the report's width
    names_q = [q for q in post.data_vars if q not in ("psi", "z") and q in prior]
    ncol = 4
    nrow = -(-len(names_q) // ncol)
    fig, ax = plt.subplots(nrow, ncol, figsize=(10.4, 2.3 * nrow + 0.4), squeeze=False)
    for axx, q in zip(ax.ravel(), names_q, strict=False):
        pv = prior[q].values.ravel()
        qv = post[q].isel(cell=i).values.ravel()
        lg = np.all(pv > 0) and np.all(qv > 0)
        tr = np.log10 if lg else (lambda v: v)
        axx.hist(tr(pv), 40, density=True, alpha=0.4, color="grey", label="prior")
        axx.hist(tr(qv), 40, density=True, alpha=0.7, label="posterior")
        axx.set_title(q, fontsize=8)
        axx.set_xlabel(("log10 " if lg else "") + f"[{_unit(q)}]", fontsize=7)
        axx.set_yticks([])
        axx.tick_params(labelsize=7)
    for axx in ax.ravel()[len(names_q) :]:
        axx.axis("off")
    fig.suptitle(f"cell {cid}: prior (grey) vs posterior (blue)", fontsize=10)
    fig.tight_layout()
    n2 = f"cell_{i:05d}_prior_posterior.png"
    _save(fig, out / n2)
    plt.close(fig)
    names.append(n2)
    n3 = _ppc_figure(idata, i, cid, out, likelihood)
    names.append(n3)
    return names


def _band(pp: np.ndarray, obs: float, circular: bool) -> tuple[float, float, float]:
    """(low, median, high) of the central PPC_PROB band; circular ones unwrapped about
    the predictive mean and returned next to the observed value (no jump at ±π)."""
    lo_q, hi_q = 0.5 * (1 - PPC_PROB), 0.5 * (1 + PPC_PROB)
    pp = pp[np.isfinite(pp)]
    if pp.size == 0:
        return np.nan, np.nan, np.nan
    if not circular:
        lo, md, hi = np.quantile(pp, [lo_q, 0.5, hi_q])
        return float(lo), float(md), float(hi)
    mu, d, o = circular_offsets(pp[None, :], np.array([obs if np.isfinite(obs) else 0.0]))
    lo, md, hi = np.quantile(d[0], [lo_q, 0.5, hi_q])
    # place the band next to the observation: obs − (o − band)
    base = (obs - o[0]) if np.isfinite(obs) else mu[0]
    return float(base + lo), float(base + md), float(base + hi)


def _ppc_figure(idata, i: int, cid, out: Path, likelihood) -> str:
    """Posterior predictive band of every channel against its measured value."""
    import matplotlib.pyplot as plt

    feats = list(idata.observed_data.data_vars)
    obs = {f: float(idata.observed_data[f].isel(cell=i)) for f in feats}
    pp = {f: idata.posterior_predictive[f].isel(cell=i).values.ravel() for f in feats}
    spec: dict[str, dict[float, str]] = {"amplitude": {}, "phase": {}}
    for f in feats:
        m = _FREQ.match(f)
        if m:
            spec[m.group(1)][float(m.group(2).replace("p", "."))] = f
    multi = len(spec["amplitude"]) > 1
    in_spec = {f for d in spec.values() for f in d.values()} if multi else set()
    others = [f for f in feats if f not in in_spec and np.isfinite(obs[f])]
    ncols = (2 if multi else 0) + len(others) + 1
    widths = ([3] * 2 if multi else []) + [1] * len(others) + [2.5]
    # at most the report's width (10.6 in at REPORT_DPI)
    fig, ax = plt.subplots(
        1, ncols, figsize=(min(10.6, 1.6 * sum(widths)), 4.2), squeeze=False, width_ratios=widths
    )
    ax = ax[0]
    k = 0
    if multi:
        for kind, unit, scale in (("amplitude", "nm", 1e9), ("phase", "rad", 1.0)):
            axx = ax[k]
            k += 1
            fr = sorted(spec[kind])
            b = np.array(
                [_band(pp[spec[kind][f]], obs[spec[kind][f]], kind == "phase") for f in fr]
            )
            y = np.array([obs[spec[kind][f]] for f in fr])
            axx.fill_between(
                fr, b[:, 0] * scale, b[:, 2] * scale, alpha=0.3, label=f"{PPC_PROB:.0%} predictive"
            )
            axx.plot(fr, b[:, 1] * scale, "-", lw=1, label="predictive median")
            inl = np.array([spec[kind][f] in likelihood for f in fr])
            axx.plot(
                np.array(fr)[inl], y[inl] * scale, "ko", ms=5, label="measured (in likelihood)"
            )
            if (~inl).any():
                axx.plot(np.array(fr)[~inl], y[~inl] * scale, "o", mfc="none", mec="r", ms=6,
                         label="measured (predicted only)")  # fmt: skip
            axx.set_xscale("log")
            if kind == "amplitude":
                axx.set_yscale("log")
            axx.set_xlabel("frequency [Hz]", fontsize=8)
            axx.set_ylabel(f"HF {kind} [{unit}]", fontsize=8)
            axx.tick_params(labelsize=7)
            axx.legend(fontsize=7)
    for f in others:
        # every other channel: its band and the measurement, in its own units
        axx = ax[k]
        k += 1
        lo, md, hi = _band(pp[f], obs[f], f.endswith("_rad"))
        col = "k" if f in likelihood else "r"
        # the channel's unit, SI-prefixed, in the label: no offset text on the axis
        sc, unit = si_scale([lo, md, hi, obs[f]], _unit(f))
        axx.plot([0, 0], [lo * sc, hi * sc], "-", color="C0", lw=10, alpha=0.4)
        axx.plot([-0.2, 0.2], [md * sc, md * sc], "-", color="C0", lw=1)
        axx.plot(0, obs[f] * sc, "o", color=col, ms=7)
        axx.set_xlim(-1, 1)
        axx.set_xticks([])
        axx.yaxis.get_major_formatter().set_useOffset(False)
        axx.set_title(f.replace("_", " ", 1), fontsize=7.5)
        axx.set_ylabel(f"[{unit}]", fontsize=7, labelpad=1)
        axx.tick_params(labelsize=7)
    axx = ax[k]
    pits, labels, colors = [], [], []
    for f in feats:
        x = pp[f]
        o = obs[f]
        if not np.isfinite(o):
            continue
        if f.endswith("_rad"):
            _, d, oo = circular_offsets(x[None, :], np.array([o]))
            x, o = d[0], oo[0]
        x = x[np.isfinite(x)]
        pits.append(float(np.mean(x < o) + 0.5 * np.mean(x == o)) if x.size else np.nan)
        labels.append(f.replace("amplitude", "amp"))
        colors.append("k" if f in likelihood else "r")
    yy = np.arange(len(pits))
    lo_q, hi_q = 0.5 * (1 - PPC_PROB), 0.5 * (1 + PPC_PROB)
    axx.axvspan(lo_q, hi_q, color="C0", alpha=0.2)
    axx.scatter(pits, yy, c=colors, s=18, zorder=3)
    axx.set_yticks(yy, labels, fontsize=7)
    axx.set_xlim(-0.02, 1.02)
    axx.set_xlabel(
        "PIT [1]: fraction of predictive draws\nbelow the measurement (band 5–95 %)", fontsize=7
    )
    axx.tick_params(labelsize=7)
    fig.suptitle(
        f"cell {cid}: posterior predictive check — bars: {PPC_PROB:.0%} predictive interval, "
        "line: median,\ndots: measured (black: in the likelihood, red: predicted only)",
        fontsize=9,
    )
    fig.tight_layout()
    name = f"cell_{i:05d}_ppc.png"
    _save(fig, out / name)
    plt.close(fig)
    return name


def _map_figures(summary, shape, out: Path) -> list[str]:
    import matplotlib.pyplot as plt

    names = []
    for q, short, label in (
        ("effective_brush_modulus_Pa", "effective_brush_modulus", "λE_b"),
        ("glassy_series_modulus_Pa", "glassy_series_modulus", "glassy series modulus g"),
    ):
        if f"{q}_mean" not in summary:
            continue
        mean = summary[f"{q}_mean"].to_numpy(dtype=float).reshape(shape)
        width = (summary[f"{q}_hdi_high"] - summary[f"{q}_hdi_low"]).to_numpy(dtype=float)
        for arr, nm, title in (
            (mean, f"map_{short}_mean.png", f"posterior mean of {label}"),
            (width.reshape(shape), f"map_{short}_hdi_width.png", f"HDI width of {label}"),
        ):
            fig, ax = plt.subplots(figsize=(5.2, 4.0))
            sc, unit = si_scale(arr, "Pa")
            im = ax.imshow(arr * sc, origin="lower")
            colorbar(fig, im, ax, f"{title} [{unit}]")
            pixel_axes(ax)
            ax.set_title(title, fontsize=9)
            fig.tight_layout()
            _save(fig, out / nm)
            plt.close(fig)
            names.append(nm)
    return names


def _domain_banner(s, scene) -> tuple[tuple[str, ...], str]:
    """The domain check's verdict (:mod:`brushmap.inference.domain`): a banner for the top
    of the page when cells lie outside, and a paragraph either way."""
    if "in_domain" not in s:
        return (), ""
    has = s["domain_tail_prob"].notna().to_numpy()
    out = int((~s["in_domain"].to_numpy(bool) & has).sum())
    if out == 0:
        return (), (
            f"Domain check: all {int(has.sum())} cells with channels lie inside the prior "
            "predictive of the scene (tail probability ≥ 1e-3)."
        )
    banner = (
        f"Domain check: {out} of {int(has.sum())} cells lie outside the prior predictive of "
        f"scene {scene.name} (tail probability < 1e-3 on the log scale of a channel or "
        "jointly): the model cannot have produced their channels, so their posteriors "
        "describe the model, not the cells. They are marked OUT OF DOMAIN below and have "
        "in_domain = False in the summary."
    )
    return (banner,), html.escape(banner)


def _law_note(idata) -> str:
    """Which series-strain law (MODEL.md §3) the scene used and what it means here."""
    law = str(idata.posterior.attrs.get("series_strain", "printed"))
    text = str(idata.posterior.attrs.get("identifiability", ""))
    return (
        f"<b>Cell law: <code>series_strain = {html.escape(law)}</code></b> "
        f"(MODEL.md §3, Eq. 5 → 6). {html.escape(text)}."
    )


def _identifiability(q: str, law: str) -> str:
    """What the features say about quantity ``q`` (beside its measured contraction)."""
    if q in ("relaxed_series_modulus_Pa", "glassy_series_modulus_Pa", "alphai_per_s"):
        return "a series modulus: every feature is a function of (a, g, αᵢ)"
    if q == "series_brush_modulus_Pa":
        return "K of Eq. 8; informed through g up to the SLS's share"
    if q == "effective_brush_modulus_Pa" and law == "consistent":
        return "= K·l_b/l_v: informed only through K (l_b prior-only)"
    if q == "brush_length_m":
        return "prior-only given K" if law == "printed" else "absent from the features: prior"
    if q == "brush_modulus_Pa":
        return "= λE_b/λ (λ known)"
    if q in ("brush_density_per_m2", "brush_stiffness_N_per_m"):
        return "its exact prior conditional given K"
    if q.startswith(("storage_modulus", "loss_modulus", "e0i", "e1i")):
        return "series modulus × (l_b + l_v)/l_v: l_b from its prior"
    return ""


def contraction_label(contraction: float) -> str:
    """What a median posterior-vs-prior contraction 1 − (sd_post/sd_prior)² says.

    ≥ :data:`INFORMED_CONTRACTION`: informed by the data; between 0 and it: mostly the
    prior; negative — the posterior is *wider* than the prior, which the data cannot do
    under a proper likelihood unless they conflict with the prior or the sampler failed —
    is said as such, not as "mostly prior"; NaN: not computed.
    """
    if not np.isfinite(contraction):
        return "not computed"
    if contraction >= INFORMED_CONTRACTION:
        return "informed"
    if contraction >= 0:
        return "mostly prior"
    return "wider than the prior: prior–data conflict or failed sampling"


def write_report(result, scene, out_dir, *, map_shape=None, hdi_prob: float = 0.94) -> Path:
    """Write the report into ``out_dir`` (created if needed) through the project's one
    HTML writer (:func:`brushmap.data.html.write_report`); returns the index path.

    Per-cell figures are written for the first :data:`MAX_CELL_FIGURES` sampled
    cells (a 4096-pixel map gets the two map PNGs and the table instead).
    """
    import pandas as pd

    from ..data.output.html import Figure, Section
    from ..data.output.html import write_report as write_html

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s = result.summary
    idata = result.idata
    cells = idata.posterior["cell"].values
    lik = tuple(s.attrs.get("likelihood_channels") or ())
    if not lik:
        lik = tuple(str(idata.posterior.attrs.get("likelihood_channels", "")).split(","))
    observed = list(idata.observed_data.data_vars)
    rows = []
    cell_figs: list[Figure] = []
    done = 0
    for i, cid in enumerate(cells):
        if bool(s["skipped"].iloc[i]):
            rows.append({"cell": str(cid), "diagnostics": "skipped (no channel)"})
            continue
        if done < MAX_CELL_FIGURES:
            for f in _cell_figures(idata, i, cid, out, lik):
                cell_figs.append(Figure(f, f"cell {cid}: {f.split('_', 2)[2][:-4]}"))
            done += 1
        ok = "ok" if bool(s["diagnostics_ok"].iloc[i]) else "FLAGGED"
        if "in_domain" in s and not bool(s["in_domain"].iloc[i]):
            ok += " OUT OF DOMAIN"
        rows.append(
            {
                "cell": str(cid),
                "channels": s["channels"].iloc[i],
                "max R-hat": float(s["r_hat_max"].iloc[i]),
                "divergences": int(s["divergences"].iloc[i]),
                "PPC coverage": float(s["ppc_coverage"].iloc[i]) if "ppc_coverage" in s else np.nan,
                "diagnostics": ok,
            }
        )
    maps = _map_figures(s, map_shape, out) if map_shape is not None else []
    law = str(idata.posterior.attrs.get("series_strain", "printed"))
    con = []
    quantities = [q for q in idata.posterior.data_vars if q not in ("psi", "z")]
    for q in quantities:
        c = s.get(f"{q}_contraction")
        med = float(np.nanmedian(c)) if c is not None and np.isfinite(c).any() else float("nan")
        con.append(
            {
                "quantity": q,
                "median contraction": med,
                "": contraction_label(med),
                "identifiability": _identifiability(q, law),
            }
        )
    tab = ppc_table(s[~s["skipped"].to_numpy(bool)], observed, lik)
    ppc = (
        tab
        if tab.empty
        else pd.DataFrame(
            {
                "channel": tab["channel"],
                "in likelihood": ["yes" if v else "no (predicted)" for v in tab["in_likelihood"]],
                "cells": tab["cells"],
                f"inside {PPC_PROB:.0%} interval": tab["inside_interval"],
                "misfit": ["" if v >= 0.5 else "misfit" for v in tab["inside_interval"]],
                "median PIT": tab["median_pit"],
            }
        )
    )
    left = [c for c in observed if c not in lik]
    cov_all = (
        float(np.nanmean(s.loc[~s["skipped"].to_numpy(bool), "ppc_coverage"]))
        if "ppc_coverage" in s
        else float("nan")
    )
    banners, domain_text = _domain_banner(s, scene)
    n_fail = int((~s["diagnostics_ok"] & ~s["skipped"]).sum())
    method = str(idata.posterior.attrs.get("method"))
    # a sampler without a Markov chain (the Laplace approximation) writes no R-hat at all
    live = ~s["skipped"].to_numpy(dtype=bool)
    chained = bool(np.isfinite(s["r_hat_max"].to_numpy(dtype=float)[live]).any())
    diag = (
        f"Cells failing diagnostics (R-hat &gt; 1.01, bulk ESS &lt; 100 or divergences): {n_fail}. "
        if chained or not live.any()
        else f"Method {html.escape(method)}: no Markov chain, so no R-hat, ESS or divergences. "
    )
    overview = [
        f"{len(cells)} cells, {int(s['skipped'].sum())} skipped, method "
        f"{html.escape(method)}, prior "
        f"{html.escape(str(idata.posterior.attrs.get('prior')))}, HDI {hdi_prob:g}. "
        f"{diag}Likelihood channels: {html.escape(', '.join(lik))}.",
        _law_note(idata),
    ]
    if domain_text:
        overview.append(domain_text)
    if left:
        overview.append(
            "Channels measured but left out of the likelihood (predicted and checked only): "
            f"{html.escape(', '.join(left))}."
        )
    note = scene.measured.left_out_note
    if note:  # the measured reason `brushmap scene` kept channels of the file out for
        overview.append(
            "Channels of the file the scene leaves out (its <code>[measured] left_out_note"
            f"</code>, measured by <code>brushmap scene</code>): {html.escape(note)}."
        )
    sections = [
        Section("overview", "Overview", tuple(overview)),
        Section(
            "inform",
            "What the data inform",
            (
                "The model has four parameters, z = (log K, log e₀, log e₁, log α), K the "
                "brush modulus of Eq. 8: the brush enters the features only through K, so "
                "<b>C, k_b and l_b are individually prior-only given K</b> — each posterior "
                "draw carries them from their exact prior conditional given K. Every feature "
                "is a function of the series moduli (a, g, αᵢ): the glassy series modulus "
                "g = K·E₂/(K + E₂) (HF amplitude and phase), the relaxed a = K·e₀/(K + e₀) "
                "and the rate αᵢ; the split of g into K and the SLS is set by the prior. "
                "Contraction = 1 − Var(posterior)/Var(prior) of the log of each quantity, "
                f"median over cells (informed: ≥ {INFORMED_CONTRACTION:g}).",
            ),
            tables=(("Contraction per quantity", pd.DataFrame(con)),),
        ),
        Section(
            "ppc",
            "Posterior predictive check",
            (
                "Per channel, the fraction of cells whose measured value lies inside its "
                f"{PPC_PROB:.0%} posterior predictive interval (the model's features plus the "
                f"scene's noise; phases compared on the circle) and the median PIT; "
                f"{cov_all:.1%} of all (cell, channel) pairs lie inside. A well-specified "
                f"model puts about {PPC_PROB:.0%} inside and PITs near 0.5.",
            ),
            figures=tuple(Figure(m, m[:-4].replace("_", " ")) for m in maps),
            tables=(("Per channel", ppc),),
        ),
        Section("cells", "Cells", tables=(("Diagnostics per cell", pd.DataFrame(rows)),)),
    ]
    if cell_figs:
        sections.append(Section("cell-figures", "Cell figures", figures=tuple(cell_figs)))
    return write_html(out, f"Posterior report — scene {scene.name}", sections, banners=banners)
