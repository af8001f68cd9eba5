"""Data commands of the ``brushmap`` CLI: ``population``, ``simulate-map``, ``read``.

Registered by :mod:`brushmap.cli` through :func:`register`. Bad input ends with a
one-line message naming the flag or file (exit code 2); outputs are validated
against :mod:`brushmap.data.schema` and written atomically.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from .cli import CLIError, add_common, add_scheduler, progress, scheduler_runner

__all__ = ["register"]


def _bar(args: argparse.Namespace, desc: str):
    """``progress(chunks, total)`` callback showing a bar unless ``--quiet``."""

    def wrap(chunks, total: int):
        return progress(chunks, total=total, desc=desc, args=args)

    return wrap


def _check_out(path: str, suffixes: tuple[str, ...], flag: str = "--out") -> None:
    """Fail fast (before computing) on an output path with the wrong suffix or folder."""
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise CLIError(f"{flag} {path}: the output must end in {' or '.join(suffixes)}")
    if not p.parent.exists():
        raise CLIError(f"{flag} {path}: output folder {p.parent} does not exist")


def _seed(value: int) -> int:
    if not 0 <= value < 2**63:
        raise CLIError(f"--seed {value}: expected a whole number in [0, 2**63)")
    return value


def cmd_population(args: argparse.Namespace) -> int:
    """``brushmap population``: synthetic cells as a CSV/Parquet table."""
    from .data.io import write_table
    from .data.population import make_population
    from .data.schema import validate_table
    from .scene import load_scene

    _check_out(args.out, (".csv", ".parquet"))
    if args.n < 1:
        raise CLIError(f"--n {args.n}: a population needs at least one cell")
    scene = load_scene(args.scene)
    df = make_population(
        scene,
        args.n,
        _seed(args.seed),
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

    from .batch import write_run_log
    from .scene import scene_to_toml

    seed = getattr(args, "seed", None)
    write_run_log(
        args.out,
        command=sys.argv,
        inputs=inputs,
        scene_toml=scene_to_toml(scene) if scene is not None else None,
        seeds={} if seed is None else {"seed": seed},
    )


def cmd_simulate_map(args: argparse.Namespace) -> int:
    """``brushmap simulate-map``: a simulated map as NetCDF."""
    from .data.io import write_netcdf
    from .data.maps import parse_shape, simulate_map
    from .data.schema import validate_map
    from .scene import load_scene

    _check_out(args.out, (".nc",))
    shape = parse_shape(args.shape, "--shape")
    pixel = None
    if args.pixel_size_um is not None:
        if not (math.isfinite(args.pixel_size_um) and args.pixel_size_um > 0):
            raise CLIError(f"--pixel-size-um {args.pixel_size_um}: expected a positive length")
        pixel = args.pixel_size_um * 1e-6
    scene = load_scene(args.scene)
    ds = simulate_map(
        scene,
        shape,
        _seed(args.seed),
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


def _scene_qs_indentation_m(scene) -> float | None:
    """The scene's indentation for ``qs_force_N`` of measured curves, if it sets one.

    Read from the scene's ``[measured] qs_indentation_m`` (None: end of approach).
    """
    measured = getattr(scene, "measured", None)
    value = getattr(measured, "qs_indentation_m", None)
    return None if value is None else float(value)


def cmd_read(args: argparse.Namespace) -> int:
    """``brushmap read``: featurise real AFM files into a measured map (NetCDF)."""
    from .data.io import write_netcdf
    from .data.measured import read_measured_map
    from .data.schema import validate_map

    _check_out(args.out, (".nc",))
    qs_m = None
    scene = None
    if args.scene is not None:
        from .scene import load_scene

        scene = load_scene(args.scene)
        qs_m = _scene_qs_indentation_m(scene)
    if args.qs_indentation_nm is not None:
        v = args.qs_indentation_nm
        if not (math.isfinite(v) and v > 0):
            raise CLIError(f"--qs-indentation-nm {v}: expected a positive, finite indentation")
        qs_m = v * 1e-9
    ds = read_measured_map([Path(f) for f in args.files], qs_indentation_m=qs_m)
    if scene is not None:
        from .scene import scene_to_toml

        ds.attrs["scene"] = scene_to_toml(scene)
    validate_map(ds, args.out)
    write_netcdf(ds, args.out)
    _log(args, scene, list(args.files))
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
    p.add_argument("--seed", type=int, default=0, help="random seed ≥ 0 (default 0)")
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
    p.add_argument("--seed", type=int, default=0, help="random seed ≥ 0 (default 0)")
    p.add_argument("--out", required=True, help="output NetCDF (.nc)")
    p.add_argument("--pixel-size-um", type=float, help="pixel spacing in µm (adds x_m, y_m)")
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
        "qs_force_N, and for relaxation holds relax_force_initial_N, relax_force_final_N, "
        "relax_rate_per_s (Eq. 17 fit, with R² against a plain SLS fit). A curve that "
        "cannot be processed gets NaN features and a qc_flag saying why.",
    )
    p.add_argument("files", nargs="+", metavar="FILE", help="AFM file(s)")
    p.add_argument("--out", required=True, help="output NetCDF (.nc)")
    p.add_argument(
        "--qs-indentation-nm",
        type=float,
        help="take qs_force_N at this indentation in nm (default: end of approach)",
    )
    p.add_argument(
        "--scene",
        help="scene stored with the map (its indentation setting, once the scene schema "
        "has one, is used unless --qs-indentation-nm is given)",
    )
    add_common(p)
    p.set_defaults(func=cmd_read)
