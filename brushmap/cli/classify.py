"""Commands ``train``, ``classify``, ``importance`` and ``ceiling`` (the mapping index).

Registered by :mod:`brushmap.cli`. Each command parses its options, calls one library
function (:func:`brushmap.classify.train.train_model`,
:func:`brushmap.classify.mapping.classify_file`,
:func:`brushmap.classify.importance.importance_study`,
:func:`brushmap.studies.ceiling.ceiling_study`) and prints; scikit-learn is imported
inside the commands.
"""

from __future__ import annotations

import argparse
import sys
import time

from .options import add_common, add_scheduler, add_seed, progress, say, scheduler_runner

__all__ = ["register"]


def _channel_list(value: str | None) -> tuple[str, ...] | None:
    if not value:
        return None
    return tuple(c.strip() for c in value.replace(",", " ").split() if c.strip())


def cmd_train(args: argparse.Namespace) -> int:
    from ..classify.model import TrainSettings
    from ..classify.train import train_model
    from ..scene import load_scene

    scene = load_scene(args.scene)
    settings = TrainSettings(
        candidates=tuple(args.candidates) if args.candidates else TrainSettings().candidates,
        cv_folds=args.folds,
        calibration=args.calibration,
        seed=args.seed,
    )

    def bar(jobs):
        return progress(jobs, total=len(jobs), desc="cross-validation", args=args)

    res = train_model(
        scene,
        args.out,
        n=args.n,
        seed=args.seed,
        population=args.population,
        channels=_channel_list(args.channels),
        settings=settings,
        metrics_path=args.metrics,
        progress=bar,
    )
    model = res.model
    m = model.meta["metrics"]
    print(
        f"model {res.model_path}: {model.method} on {', '.join(model.channels)} (n = {res.n_train})"
    )
    print(f"{'candidate':<24} {'ROC AUC':>8} {'Brier':>8} {'ECE':>8} {'log loss':>9}")
    for c, cm in model.meta["cv"].items():
        mark = " *" if c == model.method else ""
        print(
            f"{c:<24} {cm['auc']:8.4f} {cm['brier']:8.4f} {cm['ece']:8.4f} "
            f"{cm['log_loss']:9.4f}{mark}"
        )
    print(
        f"cross-validated ({settings.cv_folds}-fold) ROC AUC {m['auc']:.4f}, "
        f"Brier {m['brier']:.4f}, ECE {m['ece']:.4f} (15 bins); metrics in {res.metrics_path}"
    )
    return 0


def cmd_classify(args: argparse.Namespace) -> int:
    from ..batch import write_run_log
    from ..classify.mapping import PoolOptions, classify_file, parse_prevalence
    from ..classify.model import load_model
    from ..classify.spatial import SpatialSettings

    opts = PoolOptions(
        spatial=args.spatial,
        prevalence=parse_prevalence(args.prevalence),
        group=args.group,
        spatial_settings=SpatialSettings(
            sweeps=args.sweeps,
            burn=args.sweeps * 2 // 5,
            seed=args.seed,
            chains=args.chains,
            workers=args.workers,
            max_sweeps=args.max_sweeps,
            target_accept=args.target_accept,
        ),
        group_method=args.group_method,
    )
    model = load_model(args.model)
    t0 = time.perf_counter()
    if len(args.input) > 1:  # many maps: one task each on the scheduler
        from ..classify.mapping import classify_files

        rows = classify_files(
            model,
            args.input,
            args.out,
            png_dir=args.png,
            options=opts,
            runner=scheduler_runner(args, "maps"),
        )
        n = sum(int(r["n_cells"][0]) for r in rows)
        k = sum(int(r["n_classified"][0]) for r in rows)
        bad = sum(int(r["n_out_of_domain"][0]) for r in rows)
        if bad:
            print(
                f"brushmap classify: warning: {bad} of {n} cells lie outside the classifier's "
                "training domain: mapping_index is NaN there (in_domain = 0)",
                file=sys.stderr,
            )
        if not args.quiet:
            print(
                f"{args.out}: {len(rows)} files, mapping_index for {k} of {n} cells "
                f"({time.perf_counter() - t0:.1f} s)",
                file=sys.stderr,
            )
        return 0
    args.input = args.input[0]
    res = classify_file(
        model, args.input, args.out, args.png, scheduler_runner(args, "classify"), opts
    )
    write_run_log(
        args.out,
        command=sys.argv,
        inputs=[args.input, args.model],
        scene_toml=model.meta.get("scene_toml"),
        seeds={"train_seed": model.meta.get("seed"), "spatial_seed": args.seed},
        extra={k: v for k, v in res.attrs.items() if isinstance(v, int | float | str)},
    )
    total = time.perf_counter() - t0
    for note in res.notes:
        print(f"brushmap classify: note: {say(args, note)}", file=sys.stderr)
    if res.domain is not None and res.domain.n_out:
        print(f"brushmap classify: warning: {res.domain.summary()}", file=sys.stderr)
    a = res.attrs
    if "prevalence_cell" in a:
        print(
            f"prevalence (EM on the class prior, per cell): {a['prevalence_cell']:.3f} "
            f"(95 % {a['prevalence_cell_lo']:.3f}–{a['prevalence_cell_hi']:.3f})",
            file=sys.stderr,
        )
    if res.spatial is not None:
        print(
            f"map-level index: prevalence {a['prevalence']:.3f} "
            f"(95 % {a['prevalence_lo']:.3f}–{a['prevalence_hi']:.3f}), coupling "
            f"{a['spatial_coupling']:.2f} ({a['spatial_coupling_lo']:.2f}–"
            f"{a['spatial_coupling_hi']:.2f}), range {a['spatial_range_px']:.1f} px, "
            f"R-hat max {a['rhat_max']:.3f}, bulk ESS min {a['ess_bulk_min']:.0f} "
            f"({res.spatial.chains} chains x {res.spatial.sweeps} NUTS sweeps, "
            f"{res.spatial.divergences} divergent), "
            f"{res.spatial.seconds:.1f} s",
            file=sys.stderr,
        )
        if res.spatial.warning():
            print(
                f"brushmap classify: warning: {say(args, res.spatial.warning())}",
                file=sys.stderr,
            )
    if not args.quiet:
        print(
            f"{res.out}: mapping_index for {res.n_classified} of {res.n_cells} cells "
            f"(classify {res.classify_time_s:.3f} s, with IO {total:.3f} s)"
            + (f"; map {res.png}" if res.png else ""),
            file=sys.stderr,
        )
    return 0


def cmd_importance(args: argparse.Namespace) -> int:
    from ..classify.importance import ImportanceSettings, importance_study
    from ..scene import load_scene

    settings = ImportanceSettings(
        n_cells=args.n,
        folds=args.folds,
        repeats=args.repeats,
        permutation_repeats=args.permutation_repeats,
        method=args.method,
        seed=args.seed,
    )

    def bar(jobs):
        return progress(jobs, total=len(jobs), desc="ablation fits", args=args)

    sweep = None if args.sweep.lower() == "none" else args.sweep
    res = importance_study(load_scene(args.scene), args.out, settings, sweep=sweep, progress=bar)
    print(res.findings)
    return 0


def cmd_ceiling(args: argparse.Namespace) -> int:
    from ..classify.model import load_model
    from ..data.output.io import write_table
    from ..scene import load_scene
    from ..studies.ceiling import CeilingSettings, ceiling_study

    model = load_model(args.model)
    scene = load_scene(args.scene) if args.scene else None
    settings = CeilingSettings(n_draws=args.draws, seed=args.seed, qmc=not args.no_qmc)

    def bar(it):
        return progress(it, total=args.repeats, desc="ceiling repeats", args=args)

    summary, cells = ceiling_study(
        scene,
        model,
        n_test=args.n_test,
        test_seed=args.test_seed,
        repeats=args.repeats,
        settings=settings,
        progress=bar,
    )
    if args.out:
        write_table(summary, args.out)
    if args.cells:
        write_table(cells, args.cells)
    for _, r in summary.iterrows():
        v = r["value"]
        vs = f"{v:.5f}" if isinstance(v, float) else str(v)
        print(f"{r['quantity']:<22} {vs:>14}  {r['note']}")
    return 0


def register(sub) -> None:
    """Add the classify commands to the ``brushmap`` parser."""
    from ..classify.model import CANDIDATES

    p = sub.add_parser(
        "train",
        help="train the mapping-index classifier",
        description="Draw a training population from the scene (or read --population), "
        "select a classifier by cross-validation, calibrate it and save it (skops) with "
        "the scene, channels, seed and versions. Prints the cross-validated ROC AUC, "
        "Brier score and expected calibration error, and saves them as JSON.",
    )
    p.add_argument("--scene", required=True, help="built-in scene name or TOML file")
    add_seed(p, help="seed of the population and the folds")
    p.add_argument("--out", required=True, help="model file (.skops)")
    p.add_argument("--n", type=int, default=10000, help="training cells drawn (default 10000)")
    p.add_argument(
        "--population", help="train on this table (.csv/.parquet, with label or is_cancer)"
    )
    p.add_argument(
        "--channels",
        help="comma- or space-separated channels to train on (default: all the scene gives)",
    )
    p.add_argument(
        "--candidates", nargs="+", choices=CANDIDATES, help="classifiers to choose among"
    )
    p.add_argument("--folds", type=int, default=5, help="cross-validation folds (default 5)")
    p.add_argument("--calibration", choices=("sigmoid", "isotonic"), default="sigmoid")
    p.add_argument("--metrics", help="metrics JSON (default: MODEL with .metrics.json)")
    add_common(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser(
        "classify",
        help="add the mapping index to a table or map",
        description="Add mapping_index = calibrated P(cancer | features) in [0, 1] and "
        "in_domain to a table (.csv/.parquet) or a map (.nc, dims y, x), carrying every "
        "other column or variable through untouched; cells outside the classifier's "
        "training domain get NaN. --spatial / --group make mapping_index the map-level "
        "posterior (mapping_index_cell keeps the per-cell one); --prevalence sets the "
        "map's class prior. --png draws the index of a map (and its truth).",
    )
    p.add_argument(
        "input",
        nargs="+",
        help="table (.csv/.parquet) or map (.nc); several: one task per file on --scheduler, "
        "written to the folder --out (and --png)",
    )
    p.add_argument("--model", required=True, help="model file from `brushmap train`")
    p.add_argument("--out", required=True, help="output (.csv/.parquet, or .nc for a map)")
    p.add_argument("--png", help="PNG of the mapping index of a map")
    g = p.add_argument_group("map-level index")
    g.add_argument(
        "--spatial",
        action="store_true",
        help="pool neighbouring cells: mapping_index becomes the map-level posterior of a "
        "latent class field whose range, strength and prevalence are learned from the map "
        "(a table needs integer x, y columns); mapping_index_cell keeps the per-cell index",
    )
    g.add_argument(
        "--prevalence",
        metavar="auto|P",
        help="class prior of the map: P in (0, 1) shifts the per-cell index to it; auto "
        "estimates it by EM (with a 95 %% interval)",
    )
    g.add_argument(
        "--group",
        metavar="COLUMN",
        help="pool the pixels whose COLUMN is equal (one cell) into one class posterior",
    )
    g.add_argument(
        "--group-method",
        choices=("mean-features", "product", "tempered"),
        default="mean-features",
        help="how a group's pixels are pooled (default mean-features; brushmap.classify.groups)",
    )
    g.add_argument(
        "--sweeps",
        type=int,
        default=1000,
        help="first run of NUTS iterations per chain, 40 %% of them warm-up (--spatial)",
    )
    g.add_argument(
        "--max-sweeps",
        type=int,
        help="cap of the adaptive run length per chain (--spatial; default 4 x --sweeps): "
        "the chains run on until R-hat <= 1.01 and bulk ESS >= 400 on every hyperparameter",
    )
    g.add_argument("--chains", type=int, default=4, help="independent chains (--spatial)")
    g.add_argument(
        "--target-accept",
        type=float,
        default=0.8,
        help="NUTS target acceptance in [0.5, 1) (--spatial; default 0.8; 0.9 where a run "
        "reports divergent transitions)",
    )
    g.add_argument(
        "--workers", type=int, default=1, help="processes running the chains (default 1)"
    )
    add_seed(g, help="seed of the spatial sampler")
    add_common(p)
    add_scheduler(p)
    p.set_defaults(func=cmd_classify)

    p = sub.add_parser(
        "importance",
        help="channel ablation and permutation importance",
        description="Held-out ROC AUC of every subset of channel groups (ablation) and "
        "permutation importance, with corrected repeated-CV 95 % intervals; writes "
        "ablation.csv, permutation.csv, importance.png and findings.md to DIR.",
    )
    p.add_argument("--scene", required=True)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--n", type=int, default=8000, help="cells (default 8000)")
    p.add_argument("--folds", type=int, default=5)
    p.add_argument("--repeats", type=int, default=2, help="CV repeats (default 2)")
    p.add_argument("--permutation-repeats", type=int, default=5)
    p.add_argument("--method", choices=CANDIDATES, default="logistic-quadratic")
    p.add_argument(
        "--sweep",
        default="sweep",
        help="scene whose sweep protocol adds the sweep channels (default sweep; none to skip)",
    )
    add_seed(p)
    add_common(p)
    p.set_defaults(func=cmd_importance)

    p = sub.add_parser(
        "ceiling",
        help="the classifier's AUC beside the Bayes-optimal ceiling",
        description="Bayes-optimal P(cancer | features) under the scene's generative model "
        "by quasi-Monte Carlo over the parameters, on held-out cells, beside the model's.",
    )
    p.add_argument("--model", required=True)
    p.add_argument("--scene", help="scene (default: the one stored in the model)")
    p.add_argument("--n-test", type=int, default=4000)
    add_seed(p, 12345, "seed of the held-out cells (not the model's training seed)", "--test-seed")
    p.add_argument("--draws", type=int, default=2**18, help="draws per class (default 2^18)")
    p.add_argument("--repeats", type=int, default=3, help="independent estimates (MC error)")
    add_seed(p, help="seed of the draws")
    p.add_argument("--no-qmc", action="store_true", help="pseudo-random instead of Sobol draws")
    p.add_argument("--out", help="summary table (.csv)")
    p.add_argument("--cells", help="per-cell table (.csv): truth, mapping index, p_bayes, ESS")
    add_common(p)
    p.set_defaults(func=cmd_ceiling)
