"""Forward commands of the ``brushmap`` CLI: ``features``, ``signals``, ``cantilever``,
``modulus`` (registered by :mod:`brushmap.cli.app` through :func:`register`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from .options import (
    CLIError,
    add_batch,
    add_common,
    check_output,
    progress_for,
    say,
    scheduler_runner,
)

__all__ = ["register"]


# --------------------------------------------------------------------------- forward commands
def _load_params(path: str, scene):
    from ..data.output.io import read_table
    from ..data.synthetic.params import cell_params_from_table

    df = read_table(path)
    cell = cell_params_from_table(df, scene.cell, src=path)
    return df, cell


def cmd_features(args: argparse.Namespace) -> int:
    import time

    from ..api import features_frame
    from ..batch import finish_run_dir, run_dir_for, write_run_log
    from ..data.output.io import write_table
    from ..data.synthetic.population import features_table
    from ..forward.features import plan_routes, route_chunks
    from ..scene import load_scene, scene_to_toml

    started = time.time()
    check_output(args.out, (".csv", ".parquet"))
    scene = load_scene(args.scene)
    route = args.route or scene.solver.route
    if args.dqm_points:
        scene = scene.with_solver(dqm_points=args.dqm_points)
    df, cell = _load_params(args.params, scene)
    size = args.chunk_size
    if size is not None and size < 1:
        raise CLIError(f"--chunk-size = {size}: must be ≥ 1")
    names = df["cell_id"].to_numpy() if "cell_id" in df else None
    run_dir = args.run_dir or run_dir_for(args.out)
    plan = plan_routes(scene, cell, route, names=names)  # refuses before any work
    manifest = {
        "command": "features",
        "scene": scene_to_toml(scene),
        "route": route,
        "params": str(Path(args.params).resolve()),
        "chunk_size": size,
        "chunks": [[r, int(idx[0]), int(idx.size)] for r, idx in route_chunks(plan, size)],
        "checksum": _checksum(args.params),
    }
    ft = features_table(
        scene,
        cell,
        route=route,
        names=names,
        chunk_size=size,
        runner=scheduler_runner(args, f"features ({route})"),
        run_dir=run_dir,
        manifest=manifest,
    )
    plan = ft.plan
    out = features_frame(df, ft, scene)  # the features and MODEL.md §11's columns
    write_table(out, args.out)
    write_run_log(
        args.out,
        command=sys.argv,
        inputs=[args.params],
        scene_toml=scene_to_toml(scene),
        extra={
            "route": route,
            "route_split": plan.split(),
            "series_strain": scene.cell.series_strain,
        },
        started=started,
    )
    finish_run_dir(run_dir, args.keep_run)
    # the split is in the run log; on stderr unless --quiet, and always when steady refused
    if not args.quiet or (plan.reason != "").any():
        print(f"brushmap features: {plan.summary()}", file=sys.stderr)
    for note in ft.notes:  # NaN channels are never silent
        print(f"brushmap features: note: {say(args, note)}", file=sys.stderr)
    return 0


def _checksum(path: str) -> str:
    from ..batch import file_checksum

    return file_checksum(path)


def cmd_signals(args: argparse.Namespace) -> int:
    """``brushmap signals`` (:func:`brushmap.api.simulate_signals`)."""
    from ..api import simulate_signals
    from ..data.output.io import write_netcdf
    from ..scene import load_scene

    check_output(args.out, (".nc",))
    scene = load_scene(args.scene)
    ds = simulate_signals(args.params, scene, args.route, progress=progress_for(args))
    write_netcdf(ds, args.out)
    return 0


def cmd_cantilever(args: argparse.Namespace) -> int:
    from ..forward.cantilever import natural_frequencies
    from ..scene import load_scene

    scene = load_scene(args.scene)
    n = args.dqm_points or scene.solver.dqm_points
    if args.modes < 1:
        raise CLIError(f"--modes = {args.modes}: must be ≥ 1")
    r = natural_frequencies(scene.cantilever, args.modes, n)
    pd.DataFrame(r).to_csv(sys.stdout, index=False, float_format="%.10g")
    return 0


def cmd_modulus(args: argparse.Namespace) -> int:
    from ..data.output.io import write_table
    from ..forward.cell import CellLaw, relaxation_parameters, storage_loss_modulus_Pa
    from ..scene import load_scene

    scene = load_scene(args.scene)
    df, cell = _load_params(args.params, scene)
    freqs = np.asarray(args.freq_Hz, dtype=float)
    if not np.all(np.isfinite(freqs)) or np.any(freqs < 0):
        raise CLIError(f"--freq-Hz {args.freq_Hz}: frequencies must be finite and ≥ 0")
    law = CellLaw.of(scene.cell)
    if scene.cell.power_law:
        out = _power_law_modulus(scene, df, cell, freqs, law)
        if args.out:
            write_table(out, args.out)
        else:
            out.to_csv(sys.stdout, index=False, float_format="%.10g")
        return 0
    ops = cell.stage_operators(law)
    p1, q0, q1 = ops.p1_s[0], ops.q0_Pa[0], ops.q1_Pa_s[0]
    e0i, e1i, ai = relaxation_parameters(p1, q0, q1)
    rows = []
    ids = df["cell_id"].to_numpy() if "cell_id" in df else np.arange(len(df))
    for f in freqs:
        Es, El = storage_loss_modulus_Pa(2 * np.pi * f, p1, q0, q1)
        rows.append(
            pd.DataFrame(
                {
                    "cell_id": ids,
                    "frequency_Hz": f,
                    "storage_modulus_Pa": Es,
                    "loss_modulus_Pa": El,
                    "e0i_Pa": e0i,
                    "e1i_Pa": e1i,
                    "alphai_per_s": ai,
                    "series_strain": law.series_strain,
                }
            )
        )
    out = pd.concat(rows, ignore_index=True)
    if args.out:
        write_table(out, args.out)
    else:
        out.to_csv(sys.stdout, index=False, float_format="%.10g")
    return 0


def _power_law_modulus(scene, df, cell, freqs, law) -> pd.DataFrame:
    """E′, E″ of the power law in series with the brush (MODEL.md §12, Eq. 8's strain over
    l_b + l_v, as the SLS rows): no e0i/e1i/alphai (the power law has no relaxation
    time)."""
    from ..forward.cell import series_brush_modulus
    from ..forward.power_law import complex_modulus_Pa, series_complex_modulus_Pa
    from ..forward.power_law_segmented import power_law_cells

    E0, beta, mu = power_law_cells(scene, cell)
    has = cell.has_brush
    lb = np.where(has, cell.brush_length_m, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        K = np.where(
            has,
            series_brush_modulus(
                cell.effective_brush_modulus_Pa, lb, cell.cell_length_m, law.series_strain
            ),
            np.inf,
        )
    ids = df["cell_id"].to_numpy() if "cell_id" in df else np.arange(len(df))
    rows = []
    for f in freqs:
        E = series_complex_modulus_Pa(
            complex_modulus_Pa(2 * np.pi * f, E0, beta, mu), K, lb, cell.cell_length_m
        )
        rows.append(
            pd.DataFrame(
                {
                    "cell_id": ids,
                    "frequency_Hz": f,
                    "storage_modulus_Pa": E.real,
                    "loss_modulus_Pa": E.imag,
                    "series_strain": law.series_strain,
                    "intracellular": "power_law",
                }
            )
        )
    return pd.concat(rows, ignore_index=True)


# --------------------------------------------------------------------------- parser
def register(sub: argparse._SubParsersAction) -> None:
    """Add the forward commands to the ``brushmap`` parser."""
    p = sub.add_parser(
        "features",
        help="feature table from a parameter table",
        description="Compute the scene's features for every row of a parameter "
        "table (MODEL.md §1 column names; missing columns take the "
        "scene's defaults).",
    )
    p.add_argument("--scene", required=True, help="built-in scene name or a TOML file")
    p.add_argument("--params", required=True, help="parameter table (.csv or .parquet)")
    p.add_argument("--out", required=True, help="output table (.csv or .parquet)")
    p.add_argument(
        "--route",
        choices=("auto", "steady", "exact", "reference"),
        help="solver route for dynamic features (default: the scene's, normally auto: "
        "steady where it is valid, exact for the other cells; steady alone refuses "
        "cells outside its validity, exit 2)",
    )
    p.add_argument("--dqm-points", type=int, help="DQM points N (default: the scene's)")
    add_batch(p)
    add_common(p)
    p.set_defaults(func=cmd_features)

    p = sub.add_parser(
        "signals",
        help="time series per cell as NetCDF",
        description="Simulate the time series (time, dynamic and quasi-static "
        "bending deflection, force) of every cell.",
    )
    p.add_argument("--scene", required=True)
    p.add_argument("--params", required=True)
    p.add_argument("--out", required=True, help="output NetCDF (.nc)")
    p.add_argument("--route", choices=("exact", "reference"), default="exact")
    add_common(p)
    p.set_defaults(func=cmd_signals)

    p = sub.add_parser(
        "cantilever",
        help="natural frequencies of the free cantilever (CSV)",
        description="Natural frequencies of the clamped-free cantilever from DQM "
        "(Eqs. 19-22), CSV on stdout: mode, beta_l, frequency_Hz.",
    )
    p.add_argument("--scene", default="force-clamp")
    p.add_argument("--modes", type=int, default=4)
    p.add_argument("--dqm-points", type=int, default=None)
    p.set_defaults(func=cmd_cantilever)

    p = sub.add_parser(
        "modulus",
        help="storage and loss modulus table (Eq. 12)",
        description="Storage and loss modulus (Eq. 12b) and the cell relaxation "
        "parameters (Eq. 10) of every cell at the given frequencies (stage 1), with the "
        "scene's [cell] series_strain (printed Eq. 6 or Eq. 5 carried through) in a column.",
    )
    p.add_argument("--params", required=True)
    p.add_argument("--freq-Hz", type=float, nargs="+", required=True)
    p.add_argument("--scene", default="force-clamp", help="scene whose [cell] gives defaults")
    p.add_argument("--out", help="output table (default: CSV on stdout)")
    p.set_defaults(func=cmd_modulus)
