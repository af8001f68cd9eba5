"""Issue 22 §3: the sampler is a type behind one small interface (the PyMC step-method
pattern), chosen once by its registry name; nothing else in the inference checks the
method's name."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

import brushmap
from brushmap.cli import build_parser
from brushmap.inference import sampling
from brushmap.inference.laplace import fit_laplace, sample_laplace
from brushmap.inference.model import likelihood_features
from brushmap.inference.priors import make_prior
from brushmap.inference.run import bytes_per_draw
from brushmap.inference.sampling import (
    SAMPLERS,
    BatchedNUTS,
    Fit,
    LaplaceSampler,
    NutpieSampler,
    Sampler,
    SamplerSettings,
    fit_cells,
)
from brushmap.scene import load_scene

PKG = Path(brushmap.__file__).parent
NAMES = {"nuts", "nutpie", "laplace"}


def test_registry_is_the_cli_choice_and_each_name_is_its_type():
    assert set(SAMPLERS) == NAMES
    ap = build_parser()
    sub = next(a for a in ap._actions if a.dest == "command").choices["infer"]
    method = next(a for a in sub._actions if a.dest == "method")
    assert tuple(method.choices) == tuple(SAMPLERS)
    for name, kind in (
        ("nuts", BatchedNUTS),
        ("nutpie", NutpieSampler),
        ("laplace", LaplaceSampler),
    ):
        s = SamplerSettings.make(method=name)
        assert type(s.sampler) is kind and s.sampler.name == name and s.sampler.settings is s
    assert BatchedNUTS.markov and NutpieSampler.markov and not LaplaceSampler.markov
    with pytest.raises(ValueError, match="method = 'hmc': expected one of nuts, nutpie, laplace"):
        SamplerSettings(method="hmc")
    # independent draws need no second chain; Markov chains do
    assert SamplerSettings.make(method="laplace", chains=1).chains == 1
    with pytest.raises(ValueError, match="chains = 1: must be ≥ 2"):
        SamplerSettings.make(method="nutpie", chains=1)


def test_file_bytes_per_draw_come_from_the_sampler_type():
    # float32: 17 quantities + ψ and z (2 × 4) + 3 channels, then the statistics
    assert bytes_per_draw("nuts", 3, 17) == 4 * (17 + 8 + 3) + 4 * 4 + 1
    assert bytes_per_draw("nutpie", 3, 17) == bytes_per_draw("nuts", 3, 17)
    assert bytes_per_draw("laplace", 3, 17) == 4 * (17 + 8 + 3) + 1


def _string_branches(path: Path) -> list[str]:
    """Comparisons of anything with a sampler's name (``method == "nuts"``,
    ``method in ("nuts", "nutpie")``)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.Compare):
            continue
        for side in (node.left, *node.comparators):
            for c in ast.walk(side):
                if isinstance(c, ast.Constant) and c.value in NAMES:
                    out.append(f"{path.name}:{node.lineno}")
    return out


def test_no_string_branching_on_the_method():
    files = [*sorted((PKG / "inference").glob("*.py")), PKG / "studies" / "infer_file.py"]
    bad = [hit for f in files for hit in _string_branches(f)]
    assert not bad, bad


@pytest.fixture(scope="module")
def cells():
    scene = load_scene("cervical")
    prior = make_prior(scene, "broad")
    ch = list(likelihood_features(scene))
    obs = brushmap.simulate_population(scene, 7, seed=4)[ch].reset_index(drop=True)
    obs.loc[2, ch[0]] = np.nan  # a second channel set
    obs.loc[5, ch] = np.nan  # a cell without channels: skipped
    return scene, prior, ch, obs


def test_laplace_sampler_equals_its_second_route(cells):
    """The Laplace type's draws, bit for bit, from the fit and the draw written out by
    hand: one fit per channel set, one stream, sets in sorted order."""
    scene, prior, ch, obs = cells
    st = SamplerSettings.make(method="laplace", draws=20, chains=3, seed=11)
    fit = fit_cells(scene, prior, obs, ch, st)
    assert fit.method == "laplace" and fit.skipped.tolist() == [i == 5 for i in range(7)]
    rng = np.random.default_rng(np.random.SeedSequence([11, 2]))
    sets = sampling.channel_sets(obs, ch)
    want = np.full((7, 3, 20, 4), np.nan)
    for cs in sorted({s for s in sets if s}):
        idx = np.array([i for i, s in enumerate(sets) if s == cs])
        # the fit of every row on the set's channels, then its rows (the fit's iterations
        # are shared by the batch: a row fitted alone moves by ~1e-7)
        lf = fit_laplace(scene, prior, {c: obs[c].to_numpy(np.float64) for c in cs}, cs)
        sub = type(lf)(lf.mode[idx], lf.cov[idx], lf.chol[idx], lf.logp[idx], lf.converged[idx])
        want[idx] = sample_laplace(sub, 3, 20, rng)
    np.testing.assert_array_equal(fit.psi, want)
    assert not fit.diverging.any() and fit.attempts.tolist() == [
        0 if i == 5 else 1 for i in range(7)
    ]


def test_a_new_sampler_is_one_subclass_in_the_registry(cells, monkeypatch):
    """The interface is all a sampler needs: a type that puts every draw at the Laplace
    mode plugs in by name, with no other change."""
    scene, prior, ch, obs = cells

    class ModeSampler(Sampler):
        name, markov, stat_bytes_per_draw = "mode", False, 1

        def sample(self, scene, prior, obs, sets, **_):
            n, c, d = len(obs), self.settings.chains, self.settings.draws
            psi = np.full((n, c, d, 4), np.nan)
            for cs, lf in sampling._laplace_by_set(scene, prior, obs, sets).items():
                idx = [i for i, s in enumerate(sets) if s == cs]
                psi[idx] = lf.mode[idx][:, None, None, :]
            skipped = np.array([not s for s in sets])
            return Fit(psi, np.zeros((n, c, d), bool), {}, skipped, sets, self.name, 0.0, 0.0)

    monkeypatch.setitem(SAMPLERS, "mode", ModeSampler)
    fit = fit_cells(scene, prior, obs, ch, SamplerSettings.make(method="mode", draws=10))
    lap = fit_cells(scene, prior, obs, ch, SamplerSettings.make(method="laplace", draws=10))
    assert fit.method == "mode"
    ok = ~fit.skipped
    # the Laplace draws scatter about the same modes
    assert np.all(
        np.abs(lap.psi[ok].mean(axis=(1, 2)) - fit.psi[ok, 0, 0]) < 5 * lap.psi[ok].std(axis=(1, 2))
    )
