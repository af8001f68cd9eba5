"""``brushmap train`` as a library function: scene → training cells → model file + metrics.

:func:`train_model` draws (or reads) the training cells, selects and calibrates the
classifier (:func:`brushmap.classify.model.train_classifier`), saves it with skops and
writes the cross-validated metrics as JSON beside it. The CLI and the studies (demo)
both call it.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from ..data.afm.brush_fit import brush_channels
from ..data.output.io import read_table, write_text
from ..data.synthetic.noise import noise_floor
from ..data.synthetic.population import make_population
from ..scene import Noise, Scene, scene_to_toml
from .model import ClassifierModel, TrainSettings, train_classifier, truth_from_table

__all__ = ["TrainResult", "metrics_path_for", "noise_floors", "train_model", "train_scene_model"]


def noise_floors(channels: Sequence[str], noise: Noise) -> list[float]:
    """Absolute noise floor of each channel
    (:func:`brushmap.data.synthetic.noise.noise_floor`; for a phase the instrument's phase
    error σ_φ0): the asinh scale of the transform."""
    return [noise_floor(c, noise) for c in channels]


def metrics_path_for(model_path: str | Path) -> Path:
    """Default metrics file of a model: ``MODEL.metrics.json`` beside it."""
    p = Path(model_path)
    return p.with_name(p.stem + ".metrics.json")


@dataclass(frozen=True)
class TrainResult:
    """A trained and saved model, where its metrics went, and the metrics report."""

    model: ClassifierModel
    model_path: Path
    metrics_path: Path
    report: dict
    n_train: int


def _channels(value: Sequence[str] | None, available: Sequence[str], src: str) -> tuple[str, ...]:
    if not value:
        return tuple(available)
    chans = tuple(value)
    bad = [c for c in chans if c not in available]
    if bad:
        raise ValueError(
            f"channels: {', '.join(bad)} not in {src} (available: {', '.join(available)})"
        )
    if len(set(chans)) != len(chans):
        raise ValueError(f"channels {','.join(chans)}: a channel is listed twice")
    return chans


def train_model(
    scene: Scene,
    out: str | Path,
    *,
    n: int = 10000,
    seed: int = 0,
    population: str | Path | None = None,
    channels: Sequence[str] | None = None,
    settings: TrainSettings | None = None,
    metrics_path: str | Path | None = None,
    progress: Callable[[Iterable], Iterable] | None = None,
) -> TrainResult:
    """Train the mapping-index classifier of ``scene`` and save it to ``out`` (.skops).

    Parameters
    ----------
    scene
        Scene whose populations give the training cells (and whose noise the floors).
    out
        Model file, ending in ``.skops``; its folder must exist.
    n, seed
        Cells drawn with :func:`brushmap.data.synthetic.population.make_population` (n ≥ 100).
    population
        Train on this table (.csv/.parquet with ``label`` or ``is_cancer``) instead.
    channels
        Channels to train on (default: all the scene's, or those of the scene the table has).
    settings
        Candidates, folds, calibration; its seed is the fold seed.
    metrics_path
        Metrics JSON (default :func:`metrics_path_for`).
    progress
        Wrapper of the loop over candidates.

    Raises
    ------
    ValueError
        A bad output path, too few cells, a scene without populations, unknown channels.
    """
    out = Path(out)
    if out.suffix.lower() != ".skops":
        raise ValueError(f"out {str(out)!r}: a model file ends in .skops")
    if not out.parent.exists():
        raise ValueError(f"out {out}: folder {out.parent} does not exist")
    model, n_train = train_scene_model(
        scene,
        n=n,
        seed=seed,
        population=population,
        channels=channels,
        settings=settings,
        progress=progress,
    )
    model.save(out)
    report = {
        "model": str(out),
        "method": model.method,
        "channels": list(model.channels),
        "n_train": model.meta["n_train"],
        "metrics": model.meta["metrics"],
        "candidates": model.meta["cv"],
        "train_time_s": model.meta["train_time_s"],
        "domain": model.meta["domain"],
    }
    mpath = Path(metrics_path) if metrics_path else metrics_path_for(out)
    write_text(json.dumps(report, indent=2, sort_keys=True) + "\n", mpath)
    return TrainResult(model, out, mpath, report, n_train)


def train_scene_model(
    scene: Scene,
    *,
    n: int = 10000,
    seed: int = 0,
    population: str | Path | pd.DataFrame | None = None,
    channels: Sequence[str] | None = None,
    settings: TrainSettings | None = None,
    progress: Callable[[Iterable], Iterable] | None = None,
) -> tuple[ClassifierModel, int]:
    """The classifier of ``scene`` and the number of training cells, in memory.

    As :func:`train_model` without the files: ``population`` may also be a DataFrame.
    """
    from ..forward.power_law_segmented import refuse_power_law

    refuse_power_law(
        scene,
        "train",
        "the populations and the classifier model the SLS cell of Eqs. 2-3",
        route_hint=False,
    )
    if population is not None:
        if isinstance(population, pd.DataFrame):
            table, src = population, "<population table>"
        else:
            table = read_table(population)
            src = str(population)
        if channels:
            available = [str(c) for c in table.columns]
        else:
            available = [c for c in (*scene.features, *brush_channels(scene)) if c in table.columns]
            if not available:
                raise ValueError(
                    f"{src}: has none of the scene's channels ({', '.join(scene.features)})"
                )
        chans = _channels(channels, available, src)
        missing = [c for c in chans if c not in table.columns]
        if missing:
            raise ValueError(f"{src}: lacks channel column(s) {', '.join(missing)}")
    else:
        if n < 100:
            raise ValueError(f"n = {n}: train on at least 100 cells")
        if not scene.populations:
            raise ValueError(
                f"scene {scene.name!r}: has no [population.*] tables to draw cells from; "
                "give population=POP.csv or a scene with populations (e.g. cervical)"
            )
        chans = _channels(
            channels, (*scene.features, *brush_channels(scene)), f"scene {scene.name}"
        )
        table = make_population(scene, n, seed)
        src = f"population of scene {scene.name} (n={n}, seed={seed})"
    y = truth_from_table(table, src)
    settings = settings or TrainSettings(seed=seed)
    meta = {
        "scene": scene.name,
        "scene_toml": scene_to_toml(scene),
        "seed": seed,
        "training_data": src,
    }
    model = train_classifier(
        table, y, chans, noise_floors(chans, scene.noise), settings, meta=meta, progress=progress
    )
    return model, len(table)
