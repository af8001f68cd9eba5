"""``brushmap design``: which protocol separates the classes best (issue 14 §4)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .options import CLIError, add_common, add_scheduler, add_seed, scheduler_runner

__all__ = ["register"]

#: Largest gap between the averaged posterior's AUC and the repeats' mean AUC that
#: design.md accepts without a Monte Carlo warning (the ceiling's MC sd is 0.001–0.004
#: on the column's default grid; docs/design.md).
MC_GAP = 0.005


def cmd_design(args: argparse.Namespace) -> int:
    """``brushmap design`` (:func:`brushmap.api.design`, then its table, figure and
    summary)."""
    from ..api import design
    from ..data.output.io import atomic_path, write_table, write_text
    from ..scene import load_scene
    from ..studies.design import (
        DesignError,
        DesignSettings,
        design_grid,
        influence,
        parse_vary,
        plot_design,
        protocol_variant,
        ranked_rows,
    )

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise CLIError(f"--out {out}: exists and is not a folder")
    if not out.parent.is_dir():
        raise CLIError(f"--out {out}: parent folder {out.parent} does not exist")
    try:
        vary = parse_vary(args.vary or [])
        settings = DesignSettings(n_cells=args.n_cells, seed=args.seed)
        scene = load_scene(args.scene)
        grid = design_grid(scene, vary or None)
        for g in grid:  # every protocol valid before any work
            protocol_variant(scene, g)
        if len(grid) > 10_000 and not args.yes:
            raise DesignError(f"the grid has {len(grid)} protocols (> 10000); pass --yes to run it")
    except DesignError as e:
        raise CLIError(str(e)) from None
    if not args.quiet:
        print(f"design: {len(grid)} protocols of scene {scene.name!r}", file=sys.stderr)
    df = design(
        scene,
        vary or None,
        n_cells=settings.n_cells,
        seed=settings.seed,
        runner=scheduler_runner(args, "protocols"),
        allow_large=args.yes,
    )
    out.mkdir(exist_ok=True)
    write_table(df, out / "design.csv")
    keys = [
        c
        for c in (
            "step_m",
            "velocity_m_per_s",
            "dither_frequency_Hz",
            "dither_amplitude_m",
            "record_s",
        )
        if c in df
    ]
    with atomic_path(out / "design.png") as tmp:
        kx, ky = plot_design(df, keys, tmp, title=f"{scene.name}")
    adm = df["admissible"].astype(bool)
    if not adm.any():
        raise CLIError(
            f"design: none of the {len(df)} protocols is admissible (largest indentation over "
            f"l_b + l_v ≤ {scene.cell.max_indentation_fraction:g}, MODEL.md §11; smallest "
            f"{df['max_indentation_fraction'].min():.3g}); design.csv lists them"
        )
    rk = ranked_rows(df)
    refused = df[adm & ~rk]  # admissible, but the steady route refuses too many draws
    lim = settings.max_refused_fraction
    if not rk.any():
        raise CLIError(
            f"design: none of the {int(adm.sum())} admissible protocols is ranked: the steady "
            f"route refuses more than {lim:.0%} of the ceiling's draws or held-out cells of "
            "each (the reference route is not used under a curved tip); design.csv lists them"
        )
    ok = df[rk]
    best = ok.loc[ok["auc_ceiling"].idxmax()]
    default = df[df["is_default"]].iloc[0]
    inf = influence(df, keys)
    bad = df[~adm]
    lines = [
        f"# Protocol design: scene {scene.name}",
        "",
        f"{len(df)} protocols, {settings.n_cells} held-out cells each, Bayes ceiling "
        f"with {settings.n_draws} draws per class and repeat; {int(adm.sum())} "
        "admissible (largest "
        f"indentation ≤ {scene.cell.max_indentation_fraction:g} of l_b + l_v, MODEL.md §11), "
        f"{len(bad)} inadmissible and not ranked"
        + (
            f", {len(refused)} admissible but not ranked (steady route refuses > {lim:.0%})"
            if len(refused)
            else ""
        )
        + ".",
        "",
        f"- default protocol: AUC {default.auc_ceiling:.3f} "
        f"({default.auc_ceiling_lo:.3f}–{default.auc_ceiling_hi:.3f}), contraction of "
        f"log λE_b {default.contraction_lambda_Eb:.3f}, stage 2 engaged in "
        f"{default.stage2_fraction_cancer:.0%} of cancerous cells",
        "- best protocol: "
        + ", ".join(f"{k} = {best[k]:g}" for k in keys)
        + f": AUC {best.auc_ceiling:.3f} ({best.auc_ceiling_lo:.3f}–{best.auc_ceiling_hi:.3f}), "
        f"contraction {best.contraction_lambda_Eb:.3f}, stage 2 engaged in "
        f"{best.stage2_fraction_cancer:.0%} of cancerous and "
        f"{best.stage2_fraction_normal:.0%} of normal cells",
        "- influence (range of the mean AUC over a key's levels): "
        + ", ".join(f"{k} {v:.3f}" for k, v in inf.items()),
        f"- design.png: the ceiling over {kx} and {ky}",
        "- best admissible protocol's largest indentation: "
        f"{best.max_indentation_fraction:.3f} of l_b + l_v",
    ]
    if "auc_ceiling_repeats" in df:  # the averaged posterior against the repeats' own AUCs
        gap = (ok["auc_ceiling"] - ok["auc_ceiling_repeats"]).abs()
        if gap.max() > MC_GAP:
            w = ok.loc[gap.idxmax()]
            lines.append(
                f"- Monte Carlo warning: the AUC of the posterior averaged over the repeats "
                f"and the repeats' own mean AUC differ by up to {gap.max():.3f} ("
                + ", ".join(f"{k} = {w[k]:g}" for k in keys)
                + f"; {int((gap > MC_GAP).sum())} ranked protocols above {MC_GAP:g}): the "
                "ceiling is under-sampled there; more draws per class move it"
            )
    if "refused_fraction_cancer" in df:  # under a curved tip (studies.design, Decision)
        left = df[["refused_fraction_normal", "refused_fraction_cancer"]].sum(axis=1)
        part = df[adm & ((left > 0) | (df["n_refused_cells"] > 0))]
    else:
        part = df.iloc[:0]
    if len(part):
        lines.append(
            "- left out (outside the steady route's validity; the reference route is not "
            "used under a curved tip; share of the normal / cancer prior, held-out cells): "
            + "; ".join(
                ", ".join(f"{k} = {r[k]:g}" for k in keys)
                + f": {100 * r.refused_fraction_normal:.2g} % / "
                f"{100 * r.refused_fraction_cancer:.2g} %, "
                f"{int(r.n_refused_cells)} of the held-out cells"
                + ("" if r.ranked else " (not ranked)")
                for _, r in part.iterrows()
            )
        )
    if len(bad):
        lines.append(
            "- inadmissible (largest indentation over l_b + l_v): "
            + "; ".join(
                ", ".join(f"{k} = {r[k]:g}" for k in keys) + f": {r.max_indentation_fraction:.2f}"
                for _, r in bad.sort_values("max_indentation_fraction").iterrows()
            )
        )
    lines.append("")
    write_text("\n".join(lines), out / "design.md")
    if not args.quiet:
        print("\n".join(lines))
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "design",
        help="which protocol separates normal from cancerous cells best",
        description="Evaluate a grid of protocols (indentation step, approach speed, dither "
        "frequency and amplitude, record length; default: 40 protocols including the "
        "scene's own) by the Bayes-optimal AUC between the scene's populations under each "
        "protocol's features and noise, with a 95 % interval, and by the posterior "
        "contraction of log lambda*E_b. Writes DIR/design.csv, DIR/design.png (the ceiling "
        "over the two most influential keys) and DIR/design.md (best protocol, the stage "
        "it engages).",
    )
    p.add_argument("--scene", default="cervical", help="scene with normal and cancer populations")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument(
        "--vary",
        nargs="+",
        metavar="KEY=v1,v2",
        help="protocol keys and values (SI units) to combine instead of the default grid, "
        "e.g. step_m=0,4e-6 velocity_m_per_s=25e-9,2.5e-6",
    )
    p.add_argument("--n-cells", type=int, default=2000, help="held-out cells per protocol")
    add_seed(p, 2026, "seed of the held-out cells")
    p.add_argument("--yes", action="store_true", help="run grids of more than 10 000 protocols")
    add_scheduler(p)
    add_common(p)
    p.set_defaults(func=cmd_design)
