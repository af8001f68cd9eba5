"""`brushmap scene`: a scene from AFM files (issue 13 §1, MODEL.md §9)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from brushmap.cli import main
from brushmap.data.afm.errors import MeasuredFileError
from brushmap.data.afm.measured_scene import derive_scene
from brushmap.data.afm.readers import read_measured_map
from brushmap.scene import SceneError, load_scene

AFM = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "afm"
MAP = AFM / "fmt-jpk-fd_map2x2_extracted.jpk-force-map"
SR = AFM / "sr_oocyte_cell1-0001.jpk-force"
CC = AFM / "fmt-jpk-cc_pr14-polymergel-2021.06.30.jpk-force"
MR = AFM / "microrheology_map4x4_2021-11-05.jpk-force-map"

pytestmark = pytest.mark.skipif(not AFM.is_dir(), reason=f"{AFM} not present")


def _afm_meta(path: Path) -> list[dict]:
    import afmformats

    return [dict(d.metadata) for d in afmformats.load_data(path)]


def test_force_map_scene_takes_instrument_and_protocol_from_the_file(tmp_path):
    d = derive_scene([MAP], tip_radius_m=5e-6, base_dir=tmp_path)
    meta = _afm_meta(MAP)
    sc = d.scene
    assert sc.cantilever.spring_constant_N_per_m == pytest.approx(
        np.median([m["spring constant"] for m in meta]), rel=1e-9
    )
    (appr,) = sc.protocol.segments
    assert appr.type == "approach"
    assert appr.velocity_m_per_s == pytest.approx(meta[0]["speed approach"], rel=0.01)
    assert appr.setpoint_N == pytest.approx(meta[0]["setpoint"], rel=1e-9)
    assert appr.sample_rate_Hz == pytest.approx(2005.0, rel=1e-6)
    # read at half the smallest largest indentation of the four curves
    ds = read_measured_map([MAP])
    assert sc.measured.qs_indentation_m == pytest.approx(
        0.5 * np.nanmin(ds["max_indentation_m"].values), rel=0.05
    )
    # --tip-radius-m alone: a sphere ([contact], MODEL.md §10), no column area S = πRδ
    assert (sc.contact.shape, sc.contact.radius_m) == ("sphere", 5e-6)
    assert "contact_area_m2" not in d.toml.split("[contact]")[0].replace("# contact", "")
    assert sc.cantilever.model == "lumped"
    # everything else is the base scene's, through `base`
    base = load_scene("cervical")
    assert sc.populations == base.populations and sc.noise == base.noise
    assert sc.features == ("qs_force_N",)
    # every value says where it came from
    for line in d.toml.splitlines():
        if "=" in line and not line.startswith(("#", "[")):
            assert "  # " in line, line
    # the file written is a valid scene that `read --scene` accepts
    p = tmp_path / "fd.toml"
    p.write_text(d.toml)
    m = read_measured_map([MAP], scene=load_scene(p))
    assert m.attrs["channels"] == "qs_force_N" and np.isfinite(m["qs_force_N"].values).all()


def test_relaxation_and_creep_scenes_have_their_hold():
    sr = derive_scene([SR]).scene
    appr, hold = sr.protocol.segments
    assert appr.setpoint_N is None and appr.duration_s == pytest.approx(1.0, abs=0.01)
    assert (hold.mode, hold.sample_rate_Hz) == ("constant-height", 256.0)
    assert hold.duration_s == pytest.approx(30.0, rel=1e-6)
    assert "relax_rate_per_s" in sr.features
    cc = derive_scene([CC]).scene
    assert cc.protocol.segments[1].mode == "constant-force"
    assert cc.protocol.segments[0].setpoint_N == pytest.approx(1e-8)
    assert "relax_rate_per_s" not in cc.features


def test_options_and_their_errors():
    d = derive_scene([MAP], contact_area_m2=1e-12, cell_length_m=5e-6, qs_indentation_m=5e-8)
    assert d.scene.cantilever.contact_area_m2 == 1e-12
    assert d.scene.cell.cell_length_m == 5e-6 and d.scene.measured.qs_indentation_m == 5e-8
    with pytest.raises(ValueError, match="not both"):
        derive_scene([MAP], contact_area_m2=1e-12, tip_radius_m=1e-6)
    with pytest.raises(SceneError, match=r"^cell_length_m = -1\.0: ") as err:
        derive_scene([MAP], cell_length_m=-1.0)
    assert "--" not in str(err.value)  # the CLI says --cell-length-m (tests/test_cli_messages.py)
    with pytest.raises(MeasuredFileError, match="mix"):
        derive_scene([MAP, SR])


def test_cli_writes_the_scene_and_refuses_bad_input(tmp_path, capsys):
    out = tmp_path / "s.toml"
    assert main(["scene", str(MAP), "--out", str(out), "--tip-radius-m", "5e-6"]) == 0
    capsys.readouterr()
    data = tomllib.loads(out.read_text())
    assert data["base"] == "cervical" and data["protocol"]["kind"] == "segmented"
    for argv in (
        ["scene", str(MAP), "--out", str(tmp_path / "s.txt")],
        ["scene", str(tmp_path / "none.jpk-force"), "--out", str(tmp_path / "n.toml")],
        ["scene", str(MAP), "--out", str(tmp_path / "n.toml"), "--base", "nope"],
        ["scene", str(MAP), "--out", str(tmp_path / "n.toml"), "--qs-indentation-m", "0"],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "Traceback" not in err[0], err
    assert not (tmp_path / "n.toml").exists()


def test_microrheology_scene_has_the_measured_modulations_drag_and_noise(tmp_path):
    from brushmap.data.afm.microrheology import read_microrheology
    from brushmap.forward.steady import beam_coefficients

    d = derive_scene([MR], tip_radius_m=5e-6, base_dir=tmp_path, lever="beam")
    sc = d.scene
    segs = sc.protocol.segments
    assert [s.type for s in segs] == ["approach", "pause"] + ["modulation"] * 6
    assert segs[1].mode == "constant-force" and segs[1].duration_s == pytest.approx(0.5)
    assert segs[0].setpoint_N == pytest.approx(5e-10, rel=1e-6)
    mods = sc.protocol.modulations
    assert [m.frequency_Hz for m in mods] == [300, 3, 100, 30, 1, 10]
    assert [m.periods for m in mods] == [20, 10, 20, 20, 5, 20]
    # the measured excitation (10-11 nm), not the 15 nm set in the header
    assert all(10e-9 < m.amplitude_m < 11e-9 for m in mods)
    ds, prot = read_microrheology(MR)
    np.testing.assert_allclose(
        [m.amplitude_m for m in mods], [m.excitation_amplitude_m for m in prot.modulation]
    )
    # the drag as beam damping reproduces the free lever's drag deflection c w / k
    c = 3 * sc.cantilever.damping_N_s_per_m2 * sc.cantilever.length_m / 8
    assert 2e-6 < c < 4e-6
    w = 2 * np.pi * np.array([1.0, 10.0])
    free = beam_coefficients(sc.cantilever, w, 9).H_A - 1
    np.testing.assert_allclose(
        np.abs(free), c * w / sc.cantilever.spring_constant_N_per_m, rtol=2e-3
    )
    assert 2e-11 < sc.noise.amplitude_m < 2e-10  # the file's own noise floor
    # read --scene accepts it; a scene with other frequencies is refused
    p = tmp_path / "mr.toml"
    p.write_text(d.toml)
    m = read_measured_map([MR], scene=load_scene(p))
    assert np.isfinite(m["qs_force_N"].values).all()
    q = tmp_path / "wrong.toml"
    q.write_text(
        d.toml.replace("frequency_Hz = 3.0", "frequency_Hz = 4.0").replace("_3Hz_", "_4Hz_")
    )
    with pytest.raises(MeasuredFileError, match="modulation frequencies"):
        read_measured_map([MR], scene=load_scene(q))


def test_round_trip_simulated_curves_through_the_readers_featurisation(tmp_path):
    """Issue 13 §1: the derived scene's simulated signals, featurised by the reader's code,
    give `brushmap features --scene SCENE.toml --route exact` back (≤ 1e-6)."""
    import pandas as pd

    from brushmap.data.afm.afm_curves import force_at_indentation
    from brushmap.data.afm.microrheology import demodulate
    from brushmap.data.output.io import read_table
    from brushmap.data.synthetic.params import cell_params_from_table
    from brushmap.forward.features import scene_signals

    scene_path = tmp_path / "mr.toml"
    argv = ["scene", str(MR), "--out", str(scene_path), "--contact-area-m2", "3e-12"]
    assert main([*argv, "--lever", "beam", "--quiet"]) == 0
    # (the exact route steps the column on the DQM beam: --lever beam, a column contact)
    # the derived scene's channels leave out qs_force_N and the drag-dominated 300 Hz;
    # the round trip covers every channel of the protocol (a child scene that names them)
    from brushmap.scene import protocol_features

    derived = load_scene(scene_path)
    assert "qs_force_N" not in derived.features
    everything = protocol_features(derived.protocol)
    scene_path = tmp_path / "mr-all.toml"
    names = ", ".join(f'"{n}"' for n in everything)
    scene_path.write_text(f'base = "mr.toml"\nchannels = [{names}]\n')
    params = pd.DataFrame({"cell_id": [0, 1, 2], "e0_Pa": [230.0, 600.0, 120.0]})
    params.to_csv(tmp_path / "p.csv", index=False)
    out = tmp_path / "f.csv"
    argv = ["features", "--scene", str(scene_path), "--params", str(tmp_path / "p.csv")]
    assert main([*argv, "--out", str(out), "--route", "exact", "--scheduler", "sync"]) == 0
    feats = read_table(out)
    scene = load_scene(scene_path)
    cells = cell_params_from_table(params, scene.cell, src="p.csv")
    sig = scene_signals(scene, cells, "exact")
    app = sig.segments[0]
    delta = scene.measured.qs_indentation_m
    for i in range(3):
        n = int(app.n_valid[i])
        qs = force_at_indentation(app.indentation_m[i, :n], app.force_N[i, :n], delta)
        assert qs == pytest.approx(feats["qs_force_N"][i], rel=1e-6)
    for s in sig.segments:
        if s.type != "modulation":
            continue
        d = demodulate(s.t_s, s.fixed_end_height_m, s.deflection_m, s.frequency_Hz)
        tag = f"{s.frequency_Hz:g}Hz"
        np.testing.assert_allclose(feats[f"hf_amplitude_{tag}_m"], d.amplitude_m, rtol=1e-6)
        np.testing.assert_allclose(feats[f"hf_phase_{tag}_rad"], d.phase_rad, atol=1e-6)
        # the excitation the reader sees is the scene's measured amplitude
        np.testing.assert_allclose(
            d.excitation_amplitude_m, s_amp(scene, s.frequency_Hz), rtol=1e-6
        )


def s_amp(scene, f: float) -> float:
    return next(m.amplitude_m for m in scene.protocol.modulations if m.frequency_Hz == f)


def test_microrheology_scene_is_lumped_with_every_channel(tmp_path):
    """Issue 20 §2: a lumped lever with the map's drag; all six modulations and qs_force_N
    (one sphere law) enter; the free-part hysteresis is reported beside the fit."""
    from brushmap.data.afm.measured_scene import free_part_drag
    from brushmap.data.afm.microrheology import (
        fit_drag_coefficient,
        ratio_from_map,
        read_microrheology,
    )

    d = derive_scene([MR], tip_radius_m=5e-6, base_dir=tmp_path)
    sc = d.scene
    assert sc.cantilever.model == "lumped" and sc.contact.shape == "sphere"
    ds, _ = read_microrheology(MR)
    fit = fit_drag_coefficient(*ratio_from_map(ds))
    assert sc.cantilever.drag_N_s_per_m == pytest.approx(fit.drag_coefficient_N_s_per_m, rel=1e-9)
    assert len(sc.features) == 13 and sc.features[0] == "qs_force_N"
    assert "hf_amplitude_300Hz_m" in sc.features
    hy = free_part_drag(MR)
    assert hy.n_curves == 16 and f"{hy.median_N_s_per_m:.2g}" in d.toml
    # a column keeps qs_force_N out (one constant S cannot serve δ* and δ₀)
    col = derive_scene([MR], contact_area_m2=3e-12, base_dir=tmp_path).scene
    assert "qs_force_N" not in col.features and len(col.features) == 12


@pytest.mark.parametrize(
    "opts, msg",
    [
        (["--tip-radius-m", "5"], "--tip-radius-m"),
        (["--tip-shape", "cone", "--tip-half-angle-deg", "90"], "--tip-half-angle-deg"),
        (["--tip-radius-m", "5e-6", "--poisson-ratio", "0.7"], "--poisson-ratio"),
        (["--tip-shape", "cone"], "--tip-half-angle-deg"),
        (
            ["--tip-shape", "pyramid", "--tip-half-angle-deg", "35", "--tip-radius-m", "5e-6"],
            "--tip-radius-m is for",
        ),
    ],
)
def test_tip_options_out_of_range_exit_2_naming_the_option(tmp_path, capsys, opts, msg):
    out = tmp_path / "s.toml"
    assert main(["scene", str(MAP), "--out", str(out), *opts]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0], err
    if "9" in opts[-1] or "5" == opts[-1] or "0.7" == opts[-1]:  # a range: say it
        assert any(r in err[0] for r in ("1e-09", "85", "0.5")), err
    assert not out.exists()


def test_tip_shapes_write_their_contact(tmp_path):
    for opts, shape in (
        (dict(tip_shape="pyramid", tip_half_angle_deg=35.0), "pyramid"),
        (dict(tip_shape="cone", tip_half_angle_deg=20.0, poisson_ratio=0.45), "cone"),
        (dict(tip_radius_m=2e-6), "sphere"),
        (dict(), "column"),
    ):
        sc = derive_scene([MAP], base_dir=tmp_path, **opts).scene
        assert sc.contact.shape == shape
    assert sc.contact.poisson_ratio == 0.5


def test_speed_spread_takes_the_median_and_records_it(monkeypatch):
    """Issue 20 §5: another lab's map whose curves' speeds spread 16-23 µm/s around the
    nominal 20: here the shared 2x2 map's curves with their heights scaled in memory
    (speed x 0.8, 0.95, 1.05, 1.15). The median is taken, the spread recorded, and the
    spread's effect on qs_force_N measured in noise sd (accepted below 1)."""
    import dataclasses

    import brushmap.data.afm.measured_scene as ms
    from brushmap.data.afm.measured import load_curves

    factors = [0.8, 0.95, 1.05, 1.15]

    def stretched(path):
        cs = load_curves(path)
        return [
            dataclasses.replace(c, height=c.height * f) for c, f in zip(cs, factors, strict=True)
        ]

    ref = derive_scene([MAP]).scene.protocol.segments[0].velocity_m_per_s
    monkeypatch.setattr(ms, "load_curves", stretched)
    d = derive_scene([MAP])
    v = d.scene.protocol.segments[0].velocity_m_per_s
    assert v == pytest.approx(ref * np.median(factors), rel=0.01)
    assert "approach speed spread" in d.toml and "noise sd" in d.toml
    eff = ms.speed_spread_effect(d.scene, [0.8 * ref, 1.15 * ref])
    # a spread the channel's noise cannot see (the cells relax slowly against the approach)
    assert 0 < eff < 1
    assert ms.speed_spread_effect(d.scene, [0.1 * ref, 10 * ref]) > eff


def test_tip_spec_names_the_option_and_range_in_the_library():
    """The library names derive_scene's parameter and the range; the CLI line names the
    flag (the same message through brushmap.cli.options.translate_message)."""
    from brushmap.cli import build_parser
    from brushmap.cli.options import command_flags, translate_message
    from brushmap.data.afm.measured_scene import tip_spec

    ap = build_parser()
    flags = command_flags(ap, ap.parse_args(["scene", "f.jpk-force", "--out", "s.toml"]))
    for args, msg in (
        (("sphere", 5.0, None, None), "tip_radius_m = 5.0: expected 1e-09 to 0.0001 m"),
        (("cone", None, 90.0, None), "tip_half_angle_deg = 90.0: expected 1 to 85 deg"),
        (("sphere", 5e-6, None, 0.7), "poisson_ratio = 0.7: expected 0 to 0.5"),
    ):
        with pytest.raises(SceneError, match=msg.replace("+", r"\+")) as err:
            tip_spec(*args)
        flag = "--" + msg.split(" ")[0].replace("_", "-")
        assert translate_message(str(err.value), flags) == flag + msg[msg.index(" ") :]


def test_leave_out_channels_keeps_the_reason_twice(tmp_path):
    """The channels line loses the left-out channels and gains the reason; [measured]
    gets left_out_note; the text parses back to the same reduced scene."""
    from brushmap.data.afm.measured_scene import leave_out_channels
    from brushmap.scene import loads_scene

    d = derive_scene([MR], tip_radius_m=5e-6, base_dir=tmp_path)
    keep = [c for c in d.scene.features if "300Hz" not in c]
    out = leave_out_channels(d, keep, 'the 300 Hz pair: "why"', tmp_path)
    assert out.scene.features == tuple(keep)
    assert out.scene.measured.left_out_note == 'the 300 Hz pair: "why"'
    line = next(ln for ln in out.toml.splitlines() if ln.startswith("channels = ["))
    assert line.endswith('left out by `brushmap scene`: the 300 Hz pair: "why"')
    assert loads_scene(out.toml, out.scene.source) == out.scene
    # everything else is unchanged
    assert out.scene.protocol == d.scene.protocol and out.scene.cantilever == d.scene.cantilever
