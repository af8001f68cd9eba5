"""brushmap: cancer-cell mapping from the mechanics of the cellular brush.

The public API (:mod:`brushmap.api`): a notebook user does everything the CLI does.

>>> import brushmap
>>> scene = brushmap.load_scene("cervical")
>>> pop = brushmap.simulate_population(scene, n=100, seed=1)
>>> len(pop)
100
"""

from . import classify  # the package, callable as the function (brushmap.api.classify)
from ._version import __version__
from .api import (
    compute_features,
    design,
    infer,
    load_scene,
    read_afm,
    scene_from_file,
    simulate_map,
    simulate_population,
    simulate_signals,
    train,
)
from .scene import Scene, SceneError, scene_to_toml

__all__ = [
    "Scene",
    "SceneError",
    "__version__",
    "classify",
    "compute_features",
    "design",
    "infer",
    "load_scene",
    "read_afm",
    "scene_from_file",
    "scene_to_toml",
    "simulate_map",
    "simulate_population",
    "simulate_signals",
    "train",
]
