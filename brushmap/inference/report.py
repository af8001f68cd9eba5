"""Posterior report: per-cell PNG figures and one HTML index page.

Per cell: posterior pairs of the brush parameters (log λE_b, log l_b, log C,
log k_b), prior versus posterior of every quantity, and a posterior predictive
check of each observed feature. For a map: PNG maps of the posterior mean and
the HDI width of ``effective_brush_modulus_Pa``. The index page has a table
of the median contraction per quantity (which quantities the data inform),
the diagnostics, and links to every cell's figures.
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from ..data.io import atomic_path, write_text
from .posterior import INFORMED_CONTRACTION, QUANTITIES

__all__ = ["write_report"]

MAX_CELL_FIGURES = 200
_PAIRS = (
    "effective_brush_modulus_Pa",
    "brush_length_m",
    "brush_density_per_m2",
    "brush_stiffness_N_per_m",
)


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=80)


def _cell_figures(idata, i: int, cid, out: Path) -> list[str]:
    import matplotlib.pyplot as plt

    post, prior = idata.posterior, idata.prior
    names = []
    # pairs
    k = len(_PAIRS)
    fig, ax = plt.subplots(k, k, figsize=(8, 8))
    for a, qa in enumerate(_PAIRS):
        xa = np.log10(post[qa].isel(cell=i).values.ravel())
        for b, qb in enumerate(_PAIRS):
            axx = ax[a, b]
            if a == b:
                axx.hist(
                    np.log10(prior[qb].values.ravel()), 40, density=True, alpha=0.4, color="grey"
                )
                axx.hist(xa, 40, density=True, alpha=0.7)
            elif a > b:
                axx.plot(np.log10(post[qb].isel(cell=i).values.ravel()), xa, ".", ms=1, alpha=0.3)
            else:
                axx.axis("off")
            if a == k - 1:
                axx.set_xlabel(f"log10 {qb}", fontsize=7)
            if b == 0:
                axx.set_ylabel(f"log10 {qa}", fontsize=7)
            axx.tick_params(labelsize=6)
    fig.suptitle(f"cell {cid}: posterior pairs (grey: prior)")
    n1 = f"cell_{i:05d}_pairs.png"
    _save(fig, out / n1)
    plt.close(fig)
    names.append(n1)
    # prior vs posterior
    fig, ax = plt.subplots(3, 5, figsize=(14, 8))
    for axx, q in zip(ax.ravel(), QUANTITIES, strict=False):
        pv = prior[q].values.ravel()
        qv = post[q].isel(cell=i).values.ravel()
        lg = np.all(pv > 0) and np.all(qv > 0)
        tr = np.log10 if lg else (lambda v: v)
        axx.hist(tr(pv), 40, density=True, alpha=0.4, color="grey", label="prior")
        axx.hist(tr(qv), 40, density=True, alpha=0.7, label="posterior")
        axx.set_title(("log10 " if lg else "") + q, fontsize=7)
        axx.tick_params(labelsize=6)
    for axx in ax.ravel()[len(QUANTITIES) :]:
        axx.axis("off")
    fig.suptitle(f"cell {cid}: prior vs posterior")
    n2 = f"cell_{i:05d}_prior_posterior.png"
    _save(fig, out / n2)
    plt.close(fig)
    names.append(n2)
    # posterior predictive
    feats = list(idata.observed_data.data_vars)
    fig, ax = plt.subplots(1, max(len(feats), 1), figsize=(4 * max(len(feats), 1), 3))
    ax = np.atleast_1d(ax)
    for axx, f in zip(ax, feats, strict=True):
        pp = idata.posterior_predictive[f].isel(cell=i).values.ravel()
        obs = float(idata.observed_data[f].isel(cell=i))
        axx.hist(pp[np.isfinite(pp)], 40, density=True, alpha=0.7)
        if np.isfinite(obs):
            axx.axvline(obs, color="k", lw=2, label="observed")
        else:
            axx.set_title("(not observed)", fontsize=7)
        axx.set_xlabel(f, fontsize=7)
        axx.tick_params(labelsize=6)
    fig.suptitle(f"cell {cid}: posterior predictive check")
    fig.tight_layout()
    n3 = f"cell_{i:05d}_ppc.png"
    _save(fig, out / n3)
    plt.close(fig)
    names.append(n3)
    return names


def _map_figures(summary, shape, out: Path) -> list[str]:
    import matplotlib.pyplot as plt

    q = "effective_brush_modulus_Pa"
    mean = summary[f"{q}_mean"].to_numpy(dtype=float).reshape(shape)
    width = (summary[f"{q}_hdi_high"] - summary[f"{q}_hdi_low"]).to_numpy(dtype=float)
    names = []
    for arr, nm, title in (
        (mean, "map_effective_brush_modulus_mean.png", "posterior mean of λE_b [Pa]"),
        (
            width.reshape(shape),
            "map_effective_brush_modulus_hdi_width.png",
            "HDI width of λE_b [Pa]",
        ),
    ):
        fig, ax = plt.subplots(figsize=(5, 4))
        im = ax.imshow(arr, origin="lower")
        fig.colorbar(im, ax=ax)
        ax.set_title(title)
        _save(fig, out / nm)
        plt.close(fig)
        names.append(nm)
    return names


def _domain_note(s, scene) -> str:
    """The domain check's verdict, for the top of the page (:mod:`brushmap.inference.domain`)."""
    if "in_domain" not in s:
        return ""
    has = s["domain_tail_prob"].notna().to_numpy()
    out = int((~s["in_domain"].to_numpy(bool) & has).sum())
    if out == 0:
        return (
            f"<p>Domain check: all {int(has.sum())} cells with channels lie inside the prior "
            "predictive of the scene (tail probability ≥ 1e-3).</p>"
        )
    return (
        f'<p style="color:#a00"><b>Domain check: {out} of {int(has.sum())} cells lie outside '
        f"the prior predictive of scene {html.escape(scene.name)}</b> (tail probability "
        "&lt; 1e-3 on the log scale of a channel or jointly): the model cannot have produced "
        "their channels, so their posteriors describe the model, not the cells. They are "
        "marked OUT OF DOMAIN below and have <code>in_domain = False</code> in the summary.</p>"
    )


def write_report(result, scene, out_dir, *, map_shape=None, hdi_prob: float = 0.94) -> Path:
    """Write the report into ``out_dir`` (created if needed); returns the index path.

    Per-cell figures are written for the first :data:`MAX_CELL_FIGURES` sampled
    cells (a 4096-pixel map gets the two map PNGs and the table instead).
    """
    import matplotlib

    matplotlib.use("Agg")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s = result.summary
    idata = result.idata
    cells = idata.posterior["cell"].values
    rows = []
    done = 0
    for i, cid in enumerate(cells):
        if bool(s["skipped"].iloc[i]):
            rows.append(
                f"<tr><td>{html.escape(str(cid))}</td><td colspan=4>skipped (no channel)</td></tr>"
            )
            continue
        links = ""
        if done < MAX_CELL_FIGURES:
            figs = _cell_figures(idata, i, cid, out)
            links = " ".join(f'<a href="{f}">{f.split("_", 2)[2][:-4]}</a>' for f in figs)
            done += 1
        ok = "ok" if bool(s["diagnostics_ok"].iloc[i]) else "<b>FLAGGED</b>"
        if "in_domain" in s and not bool(s["in_domain"].iloc[i]):
            ok += " <b>OUT OF DOMAIN</b>"
        rows.append(
            f"<tr><td>{html.escape(str(cid))}</td><td>{s['channels'].iloc[i]}</td>"
            f"<td>{s['r_hat_max'].iloc[i]:.4f}</td><td>{int(s['divergences'].iloc[i])}</td>"
            f"<td>{ok}</td><td>{links}</td></tr>"
        )
    maps = _map_figures(s, map_shape, out) if map_shape is not None else []
    con = []
    for q in QUANTITIES:
        c = s.get(f"{q}_contraction")
        med = float(np.nanmedian(c)) if c is not None else float("nan")
        inf = "informed" if med >= INFORMED_CONTRACTION else "mostly prior"
        con.append(f"<tr><td>{q}</td><td>{med:.3f}</td><td>{inf}</td></tr>")
    page = f"""<!doctype html><html><head><meta charset="utf-8">
<title>brushmap posterior report: {html.escape(scene.name)}</title></head><body>
<h1>Posterior report — scene {html.escape(scene.name)}</h1>
{_domain_note(s, scene)}
<p>{len(cells)} cells, {int(s["skipped"].sum())} skipped, method
{html.escape(str(idata.posterior.attrs.get("method")))}, prior
{html.escape(str(idata.posterior.attrs.get("prior")))}, HDI {hdi_prob:g}.
Cells failing diagnostics (R-hat &gt; 1.01, bulk ESS &lt; 100 or divergences): {
        int((~s["diagnostics_ok"] & ~s["skipped"]).sum())
    }.</p>
<h2>What the data inform</h2>
<p>The model has four parameters, z = (log λE_b, log e₀, log e₁, log α): the brush
enters the features only through λE_b = λ C k_b l_b (at fixed λE_b the brush length
cancels from every feature), so <b>C, k_b and l_b are individually prior-only given
λE_b</b> — each posterior draw carries them from their exact prior conditional given
λE_b. Of z the features measure mostly the glassy series modulus
g = λE_b·E₂/(λE_b + E₂) (HF amplitude and phase; ≈ E′ at the dithering frequency)
and e₁ᵢαᵢ (quasi-static force); the split of g into λE_b and the SLS is set by the
prior. Contraction = 1 − Var(posterior)/Var(prior) of the log of each quantity,
median over cells (informed: ≥ {INFORMED_CONTRACTION:g}).</p>
<table border=1><tr><th>quantity</th><th>median contraction</th><th></th></tr>
{"".join(con)}</table>
{"".join(f'<p><img src="{m}"></p>' for m in maps)}
<h2>Cells</h2><table border=1><tr><th>cell</th><th>channels</th><th>max R-hat</th>
<th>divergences</th><th>diagnostics</th><th>figures</th></tr>{"".join(rows)}</table>
</body></html>"""
    idx = out / "index.html"
    write_text(page, idx)
    return idx
