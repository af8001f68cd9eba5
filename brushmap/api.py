"""The Python API: everything the CLI does, from a notebook (``import brushmap``).

Each function takes and returns in-memory objects — a :class:`~brushmap.scene.Scene`,
pandas DataFrames (tables, one row per cell), xarray Datasets (maps with dims
``(y, x)``; signals), ArviZ ``InferenceData`` (posteriors) and the fitted classifier —
and writes nothing. The CLI commands are thin wrappers over the same library
functions (and add files, logs and progress bars). Heavy dependencies (PyMC, Dask,
afmformats) are imported on first use, so ``import brushmap`` stays light.

Errors are the library's: ``ValueError`` subclasses whose messages name the parameter
and the allowed range (:class:`~brushmap.scene.SceneError` for scenes,
:class:`~brushmap.data.output.io.InputError` for data, ``RouteError`` for a route that cannot
serve a cell).

Example
-------
>>> import brushmap
>>> scene = brushmap.load_scene("cervical")
>>> pop = brushmap.simulate_population(scene, n=200, seed=1)
>>> sorted(set(pop["label"]))
['cancer', 'normal']
>>> model = brushmap.train(scene, n=400, seed=1)            # doctest: +SKIP
>>> m = brushmap.simulate_map(scene, (16, 16), seed=2)      # doctest: +SKIP
>>> idx = brushmap.classify(m, model)                       # doctest: +SKIP
>>> idx["mapping_index"].shape                              # doctest: +SKIP
(16, 16)
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .scene import Scene
from .scene import load_scene as _load_scene

__all__ = [
    "classify",
    "compute_features",
    "design",
    "infer",
    "load_scene",
    "read_afm",
    "scene_from_file",
    "simulate_map",
    "simulate_population",
    "simulate_signals",
    "train",
]


def _scene(scene: Scene | str | Path) -> Scene:
    return scene if isinstance(scene, Scene) else _load_scene(scene)


def load_scene(name_or_path: str | Path) -> Scene:
    """A built-in scene (``relaxation``, ``force-clamp``, ``sweep``, ``cervical``) or a
    user's TOML file (which may say ``base = "cervical"`` and override keys).

    Example
    -------
    >>> import brushmap
    >>> brushmap.load_scene("cervical").protocol.kind
    'force-clamp'
    """
    return _load_scene(name_or_path)


def simulate_population(
    scene: Scene | str,
    n: int,
    seed: int,
    *,
    noisy: bool = True,
    route: str = "auto",
    progress=None,
):
    """Synthetic normal and cancerous cells (MODEL.md §7): a DataFrame with ``cell_id``,
    ``label``, the true parameters, the derived moduli and the (noisy) features.

    ``progress(chunks, total)`` may wrap the feature chunks (a progress bar; the CLI's).

    Example
    -------
    >>> import brushmap
    >>> pop = brushmap.simulate_population("cervical", n=50, seed=3)
    >>> {"label", "qs_force_N", "hf_amplitude_m"} <= set(pop.columns)
    True
    """
    from .data.synthetic.population import make_population

    return make_population(_scene(scene), n, seed, noisy=noisy, route=route, progress=progress)


def simulate_map(
    scene: Scene | str,
    shape: tuple[int, int] | str,
    seed: int,
    *,
    noisy: bool = True,
    route: str = "auto",
    pixel_size_m: float | None = None,
    progress=None,
    runner=None,
):
    """A simulated map (xarray Dataset, dims ``(y, x)``) with coherent cancerous regions;
    the truth is kept as ``true_*`` variables and ``is_cancer``.

    ``shape`` is ``(ny, nx)`` or ``"64x64"``. ``progress(chunks, total)`` may wrap the
    feature chunks; ``runner`` (a :class:`brushmap.batch.Runner`) runs them on a Dask
    scheduler (default: in this process). Neither changes the result.

    Example
    -------
    >>> import brushmap
    >>> m = brushmap.simulate_map("cervical", (4, 5), seed=1)
    >>> dict(m.sizes)
    {'y': 4, 'x': 5}
    """
    from .data.synthetic.maps import parse_shape
    from .data.synthetic.maps import simulate_map as _simulate_map

    if isinstance(shape, str):
        shape = parse_shape(shape, "shape")
    return _simulate_map(
        _scene(scene),
        tuple(shape),
        seed,
        noisy=noisy,
        route=route,
        pixel_size_m=pixel_size_m,
        progress=progress,
        runner=runner,
    )


def _cells(params, scene: Scene):
    """(table, CellParams) of a DataFrame, a dict of columns or a table file (.csv or
    .parquet; its errors name the file)."""
    import pandas as pd

    from .data.synthetic.params import cell_params_from_table

    src = "params"
    if isinstance(params, str | Path):
        from .data.output.io import read_table

        src = str(params)
        df = read_table(params)
    else:
        df = params if isinstance(params, pd.DataFrame) else pd.DataFrame(params)
    return df, cell_params_from_table(df, scene.cell, src=src)


def compute_features(params, scene: Scene | str, route: str = "auto"):
    """The scene's noise-free features of every row of ``params`` (a DataFrame or a dict
    of columns; missing parameter columns take the scene's ``[cell]`` defaults).

    Returns a copy of ``params`` with one column per feature and the admissibility
    columns of MODEL.md §11 (``indentation_fraction``, ``admissible``) — the table
    ``brushmap features`` writes, column for column; ``attrs["route_split"]`` says how
    many cells each route served and ``attrs["notes"]`` why a channel is NaN.

    Example
    -------
    >>> import brushmap
    >>> f = brushmap.compute_features({"brush_density_per_m2": [300e12, 180e12]}, "cervical")
    >>> bool((f["qs_force_N"] > 0).all())
    True
    """
    from .data.synthetic.population import features_table

    sc = _scene(scene)
    df, cell = _cells(params, sc)
    ft = features_table(sc, cell, route=route)
    out = features_frame(df, ft, sc)
    out.attrs["route_split"] = ft.plan.split()
    out.attrs["notes"] = list(ft.notes)
    return out


def features_frame(df, ft, scene: Scene):
    """``df`` with the features of ``ft`` (``data.synthetic.population.features_table``)
    and their admissibility columns (MODEL.md §11): what ``compute_features`` returns and
    ``brushmap features`` writes."""
    out = df.copy()
    for k, v in ft.features.items():
        out[k] = v
    for k, v in ft.admissibility_columns(scene).items():
        out[k] = v
    return out


def simulate_signals(params, scene: Scene | str, route: str = "exact", *, progress=None):
    """The time series (dynamic and quasi-static deflection, force; per segment for a
    measured protocol) of every row of ``params`` (a DataFrame, a dict of columns or a
    .csv/.parquet table), as an xarray Dataset with a ``cell`` dimension (``cell_id``
    where the table has it). ``progress(chunks, total=, desc=)`` may wrap the chunks."""
    import numpy as np

    from .data.synthetic.signals import signals_dataset

    sc = _scene(scene)
    df, cell = _cells(params, sc)
    ids = df["cell_id"].to_numpy() if "cell_id" in df else np.arange(len(df))
    kw = {} if progress is None else {"progress": progress}
    return signals_dataset(sc, cell, ids, route, **kw)


def scene_from_file(
    paths: Sequence[str | Path] | str | Path,
    *,
    out: str | Path | None = None,
    base: str = "cervical",
    screen: bool = True,
    **options: Any,
) -> Scene:
    """A scene whose instrument and protocol come from AFM files (MODEL.md §9–10).

    ``options`` are those of :func:`brushmap.data.afm.measured_scene.derive_scene`
    (``tip_radius_m``, ``contact_area_m2``, ``cell_length_m``, ``qs_indentation_m``,
    ``name``, …). With ``out`` the TOML — every line commented with where its value
    came from — is also written there (atomically).

    ``screen`` (microrheology maps): the map is read with the derived scene and every
    channel that lies outside the ``broad`` prior predictive in every pixel is left out
    of ``channels``, with the measured reason on the ``channels`` line and in
    ``[measured] left_out_note`` (:func:`brushmap.inference.domain.screen_channels`;
    issue 20 §2). ``screen=False`` keeps every channel (``infer`` then refuses with the
    same reason).
    """
    from .data.afm.measured_scene import derive_scene
    from .data.output.io import write_text

    ps = [Path(paths)] if isinstance(paths, str | Path) else [Path(p) for p in paths]
    base_dir = Path(out).resolve().parent if out is not None else None
    derived = derive_scene(ps, base=base, base_dir=base_dir, **options)
    if screen and derived.scene.protocol.modulations:
        derived = _screen_derived_channels(derived, ps, base_dir)
    if out is not None:
        write_text(derived.toml, out)
    return derived.scene


def _screen_derived_channels(derived, paths: list[Path], base_dir):
    """The prior-predictive screen of :func:`scene_from_file` (its docstring)."""
    import numpy as np

    from .data.afm.measured_scene import leave_out_channels
    from .data.output.io import library_output
    from .inference.domain import screen_channels
    from .inference.inputs import cell_input
    from .inference.priors import make_prior

    scene = derived.scene
    with library_output(str(paths[0])):
        ds = read_afm(paths, scene)
    feats = cell_input(ds, list(scene.features), str(paths[0])).features
    sc = screen_channels(scene, feats, make_prior(scene, "broad"))
    if not sc.left_out:
        return derived
    tangents = []
    for m in sorted(scene.protocol.modulations, key=lambda m: m.frequency_Hz):
        tag = f"{m.frequency_Hz:g}Hz"
        e1, e2 = (ds.get(f"{k}_modulus_{tag}_Pa") for k in ("storage", "loss"))
        if e1 is not None and e2 is not None:
            with np.errstate(invalid="ignore", divide="ignore"):
                tangents.append(f"{tag[:-2]} Hz {np.nanmedian(e2.values / e1.values):.2g}")
    note = sc.reason
    if tangents:
        note += "; measured loss tangent E''/E' (median over pixels): " + ", ".join(tangents)
    if "spectrum_best_model" in ds:
        best = ds["spectrum_best_model"].values.ravel().astype(str)
        n_pl = int((best == "power_law").sum())
        note += (
            f"; the read's spectrum fit prefers the power law (MODEL.md §12) to the SLS by "
            f"BIC in {n_pl} of {int((best != '').sum())} pixels"
        )
    return leave_out_channels(derived, sc.kept, note, base_dir)


def read_afm(
    paths: Sequence[str | Path] | str | Path,
    scene: Scene | str | None = None,
    *,
    qs_indentation_m: float | None = None,
):
    """Measured AFM files (JPK force maps, QI, single curves, holds, microrheology maps)
    featurised into a map (xarray Dataset), read the way ``scene`` says.

    ``qs_force_N`` is read at ``qs_indentation_m`` (default: the scene's
    ``[measured] qs_indentation_m``), never at the trigger setpoint.
    """
    from .data.afm.readers import read_measured_map
    from .scene import scene_to_toml

    ps = [Path(paths)] if isinstance(paths, str | Path) else [Path(p) for p in paths]
    sc = None if scene is None else _scene(scene)
    ds = read_measured_map(ps, qs_indentation_m=qs_indentation_m, scene=sc)
    if sc is not None:
        ds.attrs["scene"] = scene_to_toml(sc)
    return ds


def infer(
    data,
    scene: Scene | str,
    method: str = "nuts",
    seed: int = 0,
    *,
    prior: str = "broad",
    draws: int | None = None,
    tune: int | None = None,
    chains: int | None = None,
    channels: Sequence[str] | None = None,
    hdi_prob: float = 0.94,
):
    """Posterior of each cell's brush parameters (MODEL.md §0; NUTS batched over cells,
    ``nutpie`` or ``laplace``).

    Parameters
    ----------
    data
        A table (DataFrame, one row per cell) or a map (Dataset with dims ``y, x``) with
        the scene's feature columns; a path to a .csv/.parquet/.nc file also works.
    scene
        The scene the data were measured or simulated under.
    method, seed, draws, tune, chains
        Sampler settings (defaults: 4 chains × 1000 draws after 200 warm-up); ``method``
        names a sampler type of :data:`brushmap.inference.sampling.SAMPLERS` (``nuts``,
        ``nutpie``, ``laplace``).
    prior
        ``broad`` or ``population``.
    channels
        Likelihood channels (default: the scene's).

    Returns
    -------
    arviz.InferenceData
        Groups ``posterior``, ``posterior_predictive``, ``sample_stats``, … with a
        ``cell`` dimension. **The per-cell summary** (means, sds, HDIs, contraction,
        class probabilities, diagnostics, ``in_domain``) is the DataFrame
        ``idata.summary`` (an attribute set on the returned object); the domain check is
        ``idata.domain``.

    Raises
    ------
    OutOfDomainError, NothingToInferError
        No cell inside the prior predictive, or no usable channel.
    """
    from .inference.sampling import SamplerSettings
    from .studies.infer_file import infer_data

    kw = {k: v for k, v in {"draws": draws, "tune": tune, "chains": chains}.items() if v}
    settings = SamplerSettings.make(method=method, seed=seed, **kw)
    res, *_ = infer_data(data, _scene(scene), prior, settings, channels=channels, hdi_prob=hdi_prob)
    idata = res.idata
    object.__setattr__(idata, "summary", res.summary)
    object.__setattr__(idata, "domain", res.domain)
    return idata


def train(
    scene: Scene | str,
    n: int = 10000,
    seed: int = 0,
    *,
    channels: Sequence[str] | None = None,
    population=None,
    settings=None,
):
    """The calibrated mapping-index classifier of ``scene``'s populations.

    Returns a :class:`~brushmap.classify.model.ClassifierModel`: scikit-learn's
    ``predict_proba`` / ``classes_`` surface over a fitted ``Pipeline`` (``.pipeline``),
    with its channels, its cross-validated metrics (``.meta["metrics"]``) and its training
    domain. ``model.save("m.skops")`` writes it as ``brushmap train`` does.
    ``population`` (a DataFrame or a table path) trains on given cells instead.
    """
    from .classify.train import train_scene_model

    model, _ = train_scene_model(
        _scene(scene),
        n=n,
        seed=seed,
        population=population,
        channels=channels,
        settings=settings,
    )
    return model


def classify(
    data,
    model,
    spatial: bool = False,
    *,
    prevalence: str | float | None = None,
    group: str | None = None,
    seed: int = 0,
):
    """``data`` (DataFrame or map Dataset) with ``mapping_index`` (NaN outside the
    training domain) and ``in_domain`` added — the same type as ``data``.

    ``spatial`` pools a map's evidence into a map-level index (``mapping_index``; the
    per-cell one is then ``mapping_index_cell``); ``prevalence`` (``"auto"`` or a number
    in (0, 1)) shifts the class prior; ``group`` pools the pixels of one cell. ``model``
    is a trained model or a path to a .skops file. The domain check is in
    ``out.attrs["domain_summary"]``.
    """
    from .classify.mapping import classify_any

    return classify_any(data, model, spatial, prevalence=prevalence, group=group, seed=seed)


def design(
    scene: Scene | str,
    vary: dict | None = None,
    *,
    n_cells: int | None = None,
    seed: int = 0,
    runner=None,
    allow_large: bool = False,
):
    """Which protocol separates the classes best: one row per protocol of the grid
    (``vary``: key → values; default grid of :func:`brushmap.studies.design.design_grid`),
    ranked by the Bayes-ceiling AUC, with the Fisher contraction of log λE_b.

    ``runner`` (a :class:`brushmap.batch.Runner`) evaluates the protocols on a Dask
    scheduler (default: in this process); ``allow_large`` runs grids of more than
    :data:`brushmap.studies.design.MAX_PROTOCOLS` protocols."""
    from .studies.design import DesignSettings, run_design

    kw = {"seed": seed}
    if n_cells is not None:
        kw["n_cells"] = n_cells
    return run_design(
        _scene(scene),
        vary=vary,
        settings=DesignSettings(**kw),
        runner=runner,
        allow_large=allow_large,
    )
