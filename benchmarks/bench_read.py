"""Time to read and featurise the real 2x2 JPK force map (``brushmap.data.afm.measured``).

Run as ``python benchmarks/bench_read.py``; :func:`run` returns the figures. The sample
file lives outside the repository in ``../shared/data/afm`` (relative to the repo root).
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

MAP = (
    Path(__file__).resolve().parents[1].parent
    / "shared"
    / "data"
    / "afm"
    / "fmt-jpk-fd_map2x2_extracted.jpk-force-map"
)


def run(repeats: int = 5, path: Path = MAP) -> dict:
    """Read and featurise ``path`` ``repeats`` times (after one warm-up).

    Parameters
    ----------
    repeats : int
        Timed repetitions.
    path : Path
        Force-map file.

    Returns
    -------
    dict
        ``file``, ``n_curves``, ``n_samples``, ``repeats``, ``times_s`` (each repeat),
        ``median_s``, ``min_s``, ``per_curve_median_s``.
    """
    from brushmap.data.afm.measured import load_curves
    from brushmap.data.afm.readers import read_measured_map

    if not path.is_file():
        raise FileNotFoundError(f"{path}: benchmark sample not found")
    curves = load_curves(path)
    read_measured_map([path])  # warm-up: imports, afmformats caches
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        read_measured_map([path])
        times.append(time.perf_counter() - t0)
    median = statistics.median(times)
    return {
        "file": path.name,
        "n_curves": len(curves),
        "n_samples": int(sum(c.force.size for c in curves)),
        "repeats": repeats,
        "times_s": times,
        "median_s": median,
        "min_s": min(times),
        "per_curve_median_s": median / len(curves),
    }


def main() -> None:
    """Print the figures of :func:`run`."""
    res = run()
    print(f"read + featurise {res['file']}: {res['n_curves']} curves, {res['n_samples']} samples")
    print("repeats [s]: " + ", ".join(f"{t:.4f}" for t in res["times_s"]))
    print(f"median {res['median_s']:.4f} s (min {res['min_s']:.4f} s)")
    print(f"{res['per_curve_median_s'] * 1e3:.1f} ms per curve")


if __name__ == "__main__":
    main()
