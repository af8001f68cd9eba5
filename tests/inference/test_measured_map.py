"""``brushmap infer`` on the shared microrheology map (issue 13 §3): its derived scene,
the domain check under both priors, the refusal of the channels no cell of the model
can produce, and (slow) per-pixel posteriors with a posterior predictive check.

Findings these tests pin down (measured on the 16 pixels; see the report of h8):

* 300 Hz: with the scene's lever drag (beam damping γ = 8c/3l), the measured 300 Hz
  response implies a negative storage modulus in every pixel; no cell of the model
  produces it, and the pair lies outside the prior predictive of any prior.
* ``qs_force_N`` (read at δ* = 0.19 µm on the approach) and the HF channels (measured
  after the pause, at the setpoint indentation of 0.4–1.4 µm) see different contact
  areas, while the scene has one S = πRδ*: jointly they lie outside the prior predictive.
* The HF channels of 1–100 Hz are inside the broad prior's predictive in every pixel
  and outside the cervical population prior's (amplitudes 3–10× the cervical cells').
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from brushmap.cli import main
from brushmap.inference.domain import (
    OutOfDomainError,
    channels_outside,
    check_domain,
    prior_predictive_reference,
)
from brushmap.inference.inputs import read_input
from brushmap.inference.model import likelihood_features, model_features
from brushmap.inference.priors import make_prior
from brushmap.scene import load_scene

AFM = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "afm"
MR = AFM / "microrheology_map4x4_2021-11-05.jpk-force-map"

pytestmark = pytest.mark.skipif(not MR.is_file(), reason=f"{MR} not present")

#: The channels of the modulations at 1–100 Hz (the likelihood of the runs below).
HF = [
    f"hf_{k}_{f}Hz_{u}"
    for f in (1, 3, 10, 30, 100)
    for k, u in (("amplitude", "m"), ("phase", "rad"))
]


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    d = tmp_path_factory.mktemp("mr")
    toml, nc = d / "mr.toml", d / "mr.nc"
    # the SU-8 beam and the column (the scene these tests describe, issue 13): --lever beam
    # and the column's S = pi R delta_mod at the modulation indentation; the default
    # scene (lumped lever, sphere) is in docs/measured_physics.md and test_measured_scene
    import math

    from brushmap.data.afm.microrheology import read_microrheology

    ds, _ = read_microrheology(MR)
    d_mod = float(np.nanmedian(ds["max_indentation_m"].values - ds["pause_height_change_m"].values))
    S = math.pi * 5e-6 * d_mod
    argv = ["scene", str(MR), "--out", str(toml), "--contact-area-m2", repr(S), "--lever", "beam"]
    assert main([*argv, "--quiet"]) == 0
    assert main(["read", str(MR), "--scene", str(toml), "--out", str(nc), "--quiet"]) == 0
    scene = load_scene(toml)
    # the derived scene's channels are the 1–100 Hz modulations (300 Hz is drag-dominated,
    # qs_force_N sees another contact area); every protocol channel is read
    assert list(likelihood_features(scene)) == HF
    inp = read_input(nc, list(model_features(scene)))
    return d, toml, nc, scene, inp


def test_domain_broad_prior_holds_the_pixels_population_prior_does_not(measured):
    _, _, _, scene, inp = measured
    for kind, n_in in (("broad", 16), ("population", 0)):
        ref = prior_predictive_reference(scene, make_prior(scene, kind), HF)
        dom = check_domain(inp.features[HF], ref)
        assert int(dom.in_domain.sum()) == n_in, (kind, dom.tail_prob)
    # under the population prior the 10–100 Hz channels are outside in every pixel
    ref = prior_predictive_reference(scene, make_prior(scene, "population"), HF)
    out, rest = channels_outside(inp.features[HF], ref)
    assert {c for c in HF if any(f"_{f}Hz_" in c for f in (10, 30, 100))} <= set(out)


def test_model_cannot_produce_300Hz(measured):
    """The scene's beam model turns the measured 300 Hz response into a cell impedance
    Z = (H_A/(1 + U/A) − 1)/H_P with Re Z < 0 in every pixel (no passive cell), while
    1–100 Hz give Re Z > 0 (an independent check of what the domain check says)."""
    _, _, _, scene, inp = measured
    from brushmap.inference.steady_pt import steady_constants

    c = steady_constants(scene)
    for j, f in enumerate(c.frequencies_Hz):
        tag = f"{f:g}Hz"
        U = inp.features[f"hf_amplitude_{tag}_m"] * np.exp(1j * inp.features[f"hf_phase_{tag}_rad"])
        HA, HP = complex(c.H_A_re[j], c.H_A_im[j]), complex(c.H_P_re[j], c.H_P_im[j])
        Z = (HA / (1 + U.to_numpy() / c.amplitudes_m[j]) - 1) / HP
        assert (Z.real < 0).all() if f == 300 else (Z.real > 0).all(), (f, Z.real)


def test_infer_refuses_all_channels_and_names_them(measured, capsys):
    """The derived scene with every channel: no pixel in domain under the broad prior —
    one line naming the 300 Hz pair and the --channels without it; nothing written."""
    d, toml, nc, scene, _ = measured
    out = d / "all.nc"
    rc = main(
        ["infer", str(nc), "--scene", str(toml), "--out", str(out), "--summary",
         str(d / "all.csv"), "--method", "laplace", "--quiet",
         "--channels", ",".join(model_features(scene))]
    )  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1
    # with the 300 Hz pair and qs_force_N (other contact area) in the likelihood the
    # channels jointly lie outside the prior predictive in every pixel
    assert "all 16 cells lie outside the domain" in err and not out.exists()


def test_infer_population_prior_refuses(measured, capsys):
    d, toml, nc, _, _ = measured
    rc = main(
        ["infer", str(nc), "--scene", str(toml), "--prior", "population", "--channels",
         ",".join(HF), "--out", str(d / "pop.nc"), "--summary", str(d / "pop.csv"),
         "--method", "laplace", "--quiet"]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and "under the population prior" in err and not (d / "pop.nc").exists()


def test_refusal_is_an_out_of_domain_error(measured):
    _, _, _, scene, inp = measured
    from brushmap.inference.run import infer_cells
    from brushmap.inference.sampling import SamplerSettings

    with pytest.raises(OutOfDomainError, match="all 16 cells lie outside the domain"):
        infer_cells(
            scene,
            make_prior(scene, "broad"),
            inp.features,
            inp.cell,
            SamplerSettings.make(method="laplace", draws=20, chains=2),
            channels=list(model_features(scene)),  # the 300 Hz pair in the likelihood
        )


@pytest.mark.slow
def test_posteriors_of_the_16_pixels_and_their_predictive_check(measured):
    """Batched NUTS, defaults (4 × 1000 + 200), broad prior, 1–100 Hz in the likelihood:
    every pixel at R-hat ≤ 1.01 without divergences; the posterior predictive check of
    all 13 channels (the 3 left out predicted only) is in the summary and the report."""
    import pandas as pd

    d, toml, nc, _, _ = measured
    out, summ, rep = d / "post.nc", d / "post.csv", d / "rep"
    rc = main(
        ["infer", str(nc), "--scene", str(toml), "--prior", "broad", "--channels",
         ",".join(HF), "--out", str(out), "--summary", str(summ), "--report", str(rep),
         "--quiet"]
    )  # fmt: skip
    assert rc == 0
    s = pd.read_csv(summ)
    assert len(s) == 16 and not s["skipped"].any() and s["in_domain"].all()
    assert (s["r_hat_max"] <= 1.01).all(), s["r_hat_max"].max()
    assert (s["divergences"] == 0).all() and (s["ess_bulk_min"] >= 400).all()
    chans = list(model_features(load_scene(toml)))
    assert len(chans) == 13
    for ch in chans:
        pit = s[f"ppc_{ch}_pit"].to_numpy()
        assert np.isfinite(pit).all() and ((pit >= 0) & (pit <= 1)).all(), ch
    assert (s["ppc_channels"] == 13).all()
    # the channels left out: predicted only, and far off (see the module docstring)
    assert (s["ppc_qs_force_N_pit"] < 0.05).all()  # the model reads a stiffer cell at δ*
    assert (s["ppc_hf_amplitude_300Hz_m_pit"] > 0.95).all()
    # the fitted channels: the one-relaxation-time cell reproduces about half of them
    inside = np.mean([((s[f"ppc_{c}_pit"] >= 0.05) & (s[f"ppc_{c}_pit"] <= 0.95)) for c in HF])
    assert 0.5 <= inside <= 0.95
    # E′, E″ at every modulation frequency, the series moduli, with their contraction
    for f in (1, 3, 10, 30, 100, 300):
        for q in (f"storage_modulus_{f}Hz_Pa", f"loss_modulus_{f}Hz_Pa"):
            assert np.isfinite(s[f"{q}_mean"]).all() and f"{q}_contraction" in s
    assert s["glassy_series_modulus_Pa_contraction"].min() > 0.5
    html = (rep / "index.html").read_text()
    assert "series_strain = printed" in html and "predicted and checked only" in html
    assert (rep / "cell_00015_ppc.png").is_file()


@pytest.mark.slow  # ≈ 40 s: the map is read twice and two prior predictives drawn
def test_scene_leaves_out_the_channels_no_pixel_can_have_and_says_why(tmp_path):
    """Issue 20 §2: `brushmap scene` (api.scene_from_file) reads the map with the derived
    scene and leaves out the channels outside the broad prior predictive in every pixel
    — on the shared map with the file's sphere and the lumped lever, the 300 Hz pair —
    keeping the measured reason on the channels line and in [measured] left_out_note.
    Independent: the unscreened scene's refusal (infer's domain check) names the same
    pair, and the note's loss tangent is the read's E''/E' median."""
    from brushmap import api
    from brushmap.data.afm.measured_scene import derive_scene
    from brushmap.inference.inputs import cell_input

    out = tmp_path / "mr.toml"
    sc = api.scene_from_file(MR, out=out, tip_radius_m=5e-6)
    full = derive_scene([MR], tip_radius_m=5e-6, base_dir=tmp_path).scene
    assert len(full.features) == 13
    assert sc.features == tuple(c for c in full.features if "300Hz" not in c)
    note = sc.measured.left_out_note
    assert note.startswith("hf_amplitude_300Hz_m, hf_phase_300Hz_rad lie outside the broad")
    assert "16 of 16 pixels are in domain" in note
    ds = api.read_afm(MR, full)
    tan300 = float(np.nanmedian(ds["loss_modulus_300Hz_Pa"] / ds["storage_modulus_300Hz_Pa"]))
    assert f"300 Hz {tan300:.2g}" in note
    # the file round-trips: the note and the reduced channels are read back
    back = load_scene(out)
    assert back.features == sc.features and back.measured.left_out_note == note
    assert "left out by `brushmap scene`" in out.read_text()
    # the same pair is what infer's domain check names for the unscreened scene
    feats = cell_input(ds, list(full.features)).features
    ref = prior_predictive_reference(full, make_prior(full, "broad"), list(full.features))
    left, n_in = channels_outside(feats, ref)
    assert left == ["hf_amplitude_300Hz_m", "hf_phase_300Hz_rad"] and n_in == 16
