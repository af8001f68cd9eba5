"""Data commands of the ``brushmap`` CLI: ``population``, ``simulate-map``, ``read``,
``scene`` — thin wrappers over :mod:`brushmap.api` that add the files, run logs and bars.

Registered by :mod:`brushmap.cli.app` through :func:`register`. Bad input ends with a
one-line message naming the flag or file (exit code 2); outputs are validated
against :mod:`brushmap.data.schema` and written atomically.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .options import (
    CLIError,
    add_common,
    add_renamed,
    add_scheduler,
    add_seed,
    check_output,
    progress,
    say,
    scheduler_runner,
)

__all__ = ["register"]


def _bar(args: argparse.Namespace, desc: str):
    """``progress(chunks, total)`` callback showing a bar unless ``--quiet``."""

    def wrap(chunks, total: int):
        return progress(chunks, total=total, desc=desc, args=args)

    return wrap


def cmd_population(args: argparse.Namespace) -> int:
    """``brushmap population``: synthetic cells as a CSV/Parquet table
    (:func:`brushmap.api.simulate_population`)."""
    from ..api import simulate_population
    from ..data.output.io import write_table
    from ..data.output.schema import validate_table
    from ..scene import load_scene

    check_output(args.out, (".csv", ".parquet"))
    if args.n < 1:
        raise CLIError(f"--n {args.n}: a population needs at least one cell")
    scene = load_scene(args.scene)
    df = simulate_population(
        scene,
        args.n,
        args.seed,
        noisy=not args.noise_free,
        route=args.route,
        progress=_bar(args, f"population ({args.route})"),
    )
    validate_table(df, args.out, kind="population")
    write_table(df, args.out)
    _log(args, scene, [])
    _print_split("population", args.route, df.attrs.get("route_split", {}))
    return 0


def _print_split(command: str, route: str, split: dict[str, int]) -> None:
    """One line on stderr, how many cells each route served — when the steady route did not
    serve them all (``auto`` fell back to exact for some; the split is also in the file)."""
    import sys

    if split and set(split) - {"steady"}:
        parts = ", ".join(f"{n} {r}" for r, n in split.items())
        print(f"brushmap {command}: route {route}: {parts} (cells)", file=sys.stderr)


def _log(args: argparse.Namespace, scene, inputs) -> None:
    """Run log beside the output (command, scene hash, seed, versions, input checksums)."""
    import sys

    from ..batch import write_run_log
    from ..scene import scene_to_toml

    seed = getattr(args, "seed", None)
    write_run_log(
        args.out,
        command=sys.argv,
        inputs=inputs,
        scene_toml=scene_to_toml(scene) if scene is not None else None,
        seeds={} if seed is None else {"seed": seed},
    )


def cmd_simulate_map(args: argparse.Namespace) -> int:
    """``brushmap simulate-map``: a simulated map as NetCDF (:func:`brushmap.api.simulate_map`)."""
    from ..api import simulate_map
    from ..data.output.io import write_netcdf
    from ..data.output.schema import validate_map
    from ..data.synthetic.maps import parse_shape
    from ..scene import load_scene

    check_output(args.out, (".nc",))
    shape = parse_shape(args.shape, "--shape")
    pixel = args.pixel_size_m  # range-checked against brushmap.fields (cli.options)
    scene = load_scene(args.scene)
    ds = simulate_map(
        scene,
        shape,
        args.seed,
        noisy=not args.noise_free,
        route=args.route,
        pixel_size_m=pixel,
        progress=_bar(args, f"map features ({args.route})"),
        runner=scheduler_runner(args, "map features"),
    )
    validate_map(ds, args.out)
    write_netcdf(ds, args.out)
    _log(args, scene, [])
    split = dict(kv.split("=") for kv in ds.attrs.get("route_split", "").split(",") if kv)
    _print_split("simulate-map", args.route, {k: int(v) for k, v in split.items()})
    return 0


def cmd_read(args: argparse.Namespace) -> int:
    """``brushmap read``: featurise real AFM files into a measured map (NetCDF;
    :func:`brushmap.api.read_afm`)."""
    from ..api import read_afm
    from ..data.output.io import write_netcdf
    from ..data.output.schema import validate_map

    check_output(args.out, (".nc",))
    scene = None
    if args.scene is not None:
        from ..scene import load_scene

        scene = load_scene(args.scene)
    qs_m = args.qs_indentation_m  # range-checked against brushmap.fields (cli.options)
    ds = read_afm([Path(f) for f in args.files], scene, qs_indentation_m=qs_m)
    if scene is not None and Path(args.scene).is_file():
        # the file itself: its comments are the provenance (attrs["scene"]: its TOML)
        ds.attrs["scene_text"] = Path(args.scene).read_text(encoding="utf-8")
    if not args.quiet:
        for note in filter(None, ds.attrs.get("undefined_channels", "").split(" | ")):
            print(f"note: not defined: {say(args, note)}", file=sys.stderr)
        flags = ds["qc_flag"].values.ravel()
        bad = [str(f) for f in flags if str(f) != "ok"]
        if bad:
            from collections import Counter

            counts = Counter(r for f in bad for r in f.split(";"))
            print(
                f"note: {len(bad)} of {flags.size} curves flagged: "
                + ", ".join(f"{k} ({n})" for k, n in counts.most_common()),
                file=sys.stderr,
            )
    validate_map(ds, args.out)
    write_netcdf(ds, args.out)
    _log(args, scene, list(args.files))
    return 0


def cmd_scene(args: argparse.Namespace) -> int:
    """``brushmap scene``: a scene whose instrument and protocol come from AFM files
    (:func:`brushmap.api.scene_from_file`, which writes the commented TOML)."""
    from ..api import scene_from_file

    check_output(args.out, (".toml",))
    sc = scene_from_file(
        [Path(f) for f in args.files],
        out=args.out,
        base=args.base,
        tip_radius_m=args.tip_radius_m,
        contact_area_m2=args.contact_area_m2,
        cell_length_m=args.cell_length_m,
        qs_indentation_m=args.qs_indentation_m,
        name=args.name,
        tip_shape=args.tip_shape,
        tip_half_angle_deg=args.tip_half_angle_deg,
        poisson_ratio=args.poisson_ratio,
        lever=args.lever,
        brush_model=args.brush_model,
        temperature_K=args.temperature_K,
        screen=not args.keep_all_channels,
    )
    if sc.measured.left_out_note:  # a modelling choice made for the user: always said
        print(f"brushmap scene: note: left out: {sc.measured.left_out_note}", file=sys.stderr)
    if not args.quiet:
        print(
            f"wrote {args.out}: {sc.protocol.kind} protocol of {len(sc.protocol.segments)} "
            f"segment(s); channels: {', '.join(sc.features)}; qs_force_N read at "
            f"{sc.measured.qs_indentation_m:g} m indentation",
            file=sys.stderr,
        )
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the data commands to the ``brushmap`` parser."""
    routes = ("auto", "steady", "exact", "reference")

    p = sub.add_parser(
        "population",
        help="synthetic normal/cancerous cells as a table",
        description="Draw N cells from the scene's populations (MODEL.md §7): one row per "
        "cell with cell_id, label, every true parameter, brush_modulus_Pa, "
        "effective_brush_modulus_Pa and the noisy features of the scene's channels. "
        "The same seed gives the same file.",
    )
    p.add_argument("--scene", default="cervical", help="built-in scene or TOML (default: cervical)")
    p.add_argument("--n", type=int, required=True, help="number of cells")
    add_seed(p)
    p.add_argument("--out", required=True, help="output table (.csv or .parquet)")
    p.add_argument(
        "--route",
        choices=routes,
        default="auto",
        help="solver route (auto: steady where valid, exact for the other cells)",
    )
    p.add_argument("--noise-free", action="store_true", help="features without measurement noise")
    add_common(p)
    p.set_defaults(func=cmd_population)

    p = sub.add_parser(
        "simulate-map",
        help="simulated map with coherent cancerous regions (NetCDF)",
        description="Simulate a (y, x) grid of cells: cancerous regions from a thresholded "
        "smooth Gaussian random field ([map] cancer_fraction, correlation_px of the scene), "
        "cell parameters from the scene's populations, features with noise; ground truth "
        "(label, is_cancer, true_<parameter>) kept in the file.",
    )
    p.add_argument("--scene", default="cervical", help="built-in scene or TOML (default: cervical)")
    p.add_argument("--shape", required=True, help="NYxNX, e.g. 64x64")
    add_seed(p)
    p.add_argument("--out", required=True, help="output NetCDF (.nc)")
    p.add_argument("--pixel-size-m", type=float, help="pixel spacing in m (adds x_m, y_m)")
    add_renamed(p, "--pixel-size-um", "--pixel-size-m", 1e-6)
    p.add_argument(
        "--route",
        choices=routes,
        default="auto",
        help="solver route (auto: steady where valid, exact for the other cells)",
    )
    p.add_argument("--noise-free", action="store_true", help="features without measurement noise")
    add_scheduler(p)
    add_common(p)
    p.set_defaults(func=cmd_simulate_map)

    p = sub.add_parser(
        "read",
        help="measured map from real AFM files (NetCDF)",
        description="Read AFM files with afmformats (JPK force maps, single curves, QI "
        "data, stress relaxation, creep compliance) and featurise every curve: "
        "qs_force_N at the scene's indentation (never at the trigger setpoint), and for "
        "relaxation holds relax_force_initial_N, relax_force_final_N, relax_rate_per_s "
        "(Eq. 17 fit). Channels that cannot be defined are named with the reason. A curve "
        "that cannot be processed gets NaN features and a qc_flag saying why; a curve "
        "with its contact at the start of the approach is flagged contact_at_start.",
    )
    p.add_argument("files", nargs="+", metavar="FILE", help="AFM file(s)")
    p.add_argument("--out", required=True, help="output NetCDF (.nc)")
    p.add_argument(
        "--qs-indentation-m",
        type=float,
        help="take qs_force_N at this indentation in m, e.g. 1e-7 (default: the scene's "
        "[measured] qs_indentation_m; never the end of the approach, which is the trigger "
        "setpoint)",
    )
    add_renamed(p, "--qs-indentation-nm", "--qs-indentation-m", 1e-9)
    p.add_argument(
        "--scene",
        help="the scene of this measurement (brushmap scene FILE --out SCENE.toml): its "
        "[measured] qs_indentation_m is used unless --qs-indentation-m is given, and the "
        "files are checked against it (spring constant, kind of pause)",
    )
    add_common(p)
    p.set_defaults(func=cmd_read)

    register_scene(sub)


def register_scene(sub: argparse._SubParsersAction) -> None:
    """Add ``brushmap scene``."""
    p = sub.add_parser(
        "scene",
        help="a scene from AFM files (instrument and protocol of the measurement)",
        description="Write a scene TOML whose instrument and protocol come from the AFM "
        "file(s): spring constant, approach speed and sample rate, trigger setpoint, hold "
        "(duration; constant height or constant force), and the indentation at which "
        "qs_force_N is read. What the files do not hold (tip geometry -> contact area, "
        "lambda, l_v, populations, priors, noise) comes from the options or from the base "
        "scene; every value's origin is written beside it as a comment. Use it with "
        "`brushmap read FILE --scene SCENE.toml` and `brushmap features --scene SCENE.toml`.",
    )
    p.add_argument("files", nargs="+", metavar="FILE", help="AFM file(s) of one measurement")
    p.add_argument("--out", required=True, help="output scene (.toml)")
    p.add_argument("--base", default="cervical", help="base scene (built-in name or TOML)")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--tip-radius-m",
        type=float,
        help="spherical tip radius R [m] (1e-9 to 1e-4); alone it means --tip-shape sphere",
    )
    g.add_argument(
        "--contact-area-m2", type=float, help="the column's tip-cell contact area S [m^2]"
    )
    p.add_argument(
        "--tip-shape",
        choices=("sphere", "pyramid", "cone", "column"),
        help="[contact] shape (MODEL.md 10; default: sphere with --tip-radius-m, else the "
        "paper's column)",
    )
    p.add_argument(
        "--tip-half-angle-deg", type=float, help="cone or pyramid half-angle [deg] (1 to 85)"
    )
    p.add_argument(
        "--poisson-ratio", type=float, help="the cell's Poisson ratio (0 to 0.5; default 0.5)"
    )
    p.add_argument(
        "--lever",
        choices=("lumped", "beam"),
        default="lumped",
        help="lumped (default, MODEL.md 10: the file's k and a drag on the lever) or the base "
        "scene's DQM beam (only where it gives the lever's geometry and material)",
    )
    p.add_argument("--cell-length-m", type=float, help="intracellular length l_v [m]")
    p.add_argument(
        "--qs-indentation-m",
        type=float,
        help="indentation delta* [m] at which qs_force_N is read (default: half the "
        "smallest largest indentation of the curves)",
    )
    p.add_argument("--name", help="scene name (default: the first file's name)")
    p.add_argument(
        "--brush-model",
        choices=("none", "steric"),
        help="steric: fit each approach with 0, 1 or 2 steric brushes on a Hertz body "
        "(MODEL.md 13; needs --tip-radius-m)",
    )
    p.add_argument(
        "--temperature-K", type=float, help="temperature of the steric law [K] (default 310.15)"
    )
    p.add_argument(
        "--keep-all-channels",
        action="store_true",
        help="microrheology maps: keep every channel (default: a channel outside the broad "
        "prior predictive in every pixel is left out, the measured reason written beside it "
        "and in [measured] left_out_note)",
    )
    add_common(p)
    p.set_defaults(func=cmd_scene)
