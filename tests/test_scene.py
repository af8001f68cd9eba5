"""Scenes: built-ins, TOML loading and validation with messages that name the key."""

from __future__ import annotations

import pytest

from brushmap.scene import BUILTIN_SCENES, SceneError, load_scene, scene_to_toml


@pytest.mark.parametrize("name", BUILTIN_SCENES)
def test_builtin_scenes_load_and_round_trip(name, tmp_path):
    s = load_scene(name)
    p = tmp_path / f"{name}.toml"
    p.write_text(scene_to_toml(s))
    s2 = load_scene(p)
    assert s2.protocol == s.protocol and s2.cantilever == s.cantilever
    assert s2.populations == s.populations and s2.noise == s.noise


def test_defaults_follow_model_md():
    fc = load_scene("force-clamp")
    p = fc.protocol
    assert (p.velocity_m_per_s, p.dither_amplitude_m, p.dither_frequency_Hz) == (
        25e-9,
        10e-9,
        (100.0,),
    )
    assert (p.record_s, p.sample_rate_Hz, p.band_Hz, fc.solver.dqm_points) == (
        8.0,
        2000.0,
        200.0,
        9,
    )
    r = load_scene("relaxation").protocol
    assert (r.step_m, r.record_s, r.sample_rate_Hz) == (200e-9, 30.0, 100.0)
    assert load_scene("sweep").protocol.dither_frequency_Hz == (40, 70, 100, 140, 200, 240)


@pytest.mark.parametrize(
    "text, key",
    [
        ("[protocol]\nfoo = 1\n", "protocol.foo"),
        ("bar = 2\n", "bar"),
        ("[protocol]\nrecord_s = -1.0\n", "protocol.record_s"),
        ("[protocol]\ndither_frequency_Hz = [1000.0]\nband_Hz = 1000.0\n", "protocol"),
        ("[protocol]\nrecord_s = 8.005\n", "protocol.record_s"),
        ("[protocol]\nrecord_s = 0.02\n", "protocol.record_s"),
        ("[cantilever]\nlength_m = 'long'\n", "cantilever.length_m"),
        ("[solver]\ndqm_points = 4\n", "solver.dqm_points"),
        ("[cell]\ne0_Pa = nan\n", "cell.e0_Pa"),
        ("[population.a]\nprior = 0.3\nbrush_length_m = 1e-6\n", "population"),
    ],
)
def test_bad_scene_names_key(tmp_path, text, key):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(SceneError) as e:
        load_scene(p)
    assert key in str(e.value) and "bad.toml" in str(e.value)


def test_nyquist_is_refused(tmp_path):
    p = tmp_path / "nyq.toml"
    p.write_text("[protocol]\ndither_frequency_Hz = [1000.0]\nband_Hz = 1000.0\n")
    with pytest.raises(SceneError, match="Nyquist"):
        load_scene(p)


def test_unknown_scene_and_bad_toml(tmp_path):
    with pytest.raises(SceneError, match="built-in scenes"):
        load_scene("nope")
    p = tmp_path / "x.toml"
    p.write_text("[[[")
    with pytest.raises(SceneError, match="not valid TOML"):
        load_scene(p)


# --------------------------------------------------------------------------- base and segments
def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_base_scene_overrides_single_keys(tmp_path):
    from brushmap.scene import load_scene

    p = _write(
        tmp_path,
        "mine.toml",
        'base = "cervical"\n[cell]\ncell_length_m = 6e-6\n'
        "[population.normal]\nbrush_length_m = { median = 2.0e-6, sigma_log = 0.1 }\n",
    )
    s, base = load_scene(p), load_scene("cervical")
    assert s.name == "mine"
    assert s.cell.cell_length_m == 6e-6 and s.protocol == base.protocol
    normal = {q.label: q for q in s.populations}["normal"]
    assert normal.params["brush_length_m"].median == 2.0e-6
    # the class's other parameters are the base's (tables merge key by key)
    base_normal = {q.label: q for q in base.populations}["normal"]
    assert normal.params["e0_Pa"] == base_normal.params["e0_Pa"]
    # chained bases resolve relative to the file; a cycle is an error naming the key
    q = _write(tmp_path, "child.toml", 'base = "mine.toml"\n[noise]\nrelative = 0.05\n')
    c = load_scene(q)
    assert c.noise.relative == 0.05 and c.cell.cell_length_m == 6e-6
    _write(tmp_path, "a.toml", 'base = "b.toml"\n')
    _write(tmp_path, "b.toml", 'base = "a.toml"\n')
    with pytest.raises(SceneError, match=r"\[base\].*cycle"):
        load_scene(tmp_path / "a.toml")
    with pytest.raises(SceneError, match="unknown scene"):
        load_scene(_write(tmp_path, "d.toml", 'base = "nope"\n'))


SEGMENTED = """
base = "cervical"
[cantilever]
spring_constant_N_per_m = 0.00973
[measured]
qs_indentation_m = 500e-9
[protocol]
kind = "segmented"
[[protocol.segment]]
type = "approach"
velocity_m_per_s = 5e-6
setpoint_N = 1.3e-8
sample_rate_Hz = 2000
[[protocol.segment]]
type = "pause"
mode = "constant-force"
duration_s = 0.5
sample_rate_Hz = 2048
[[protocol.segment]]
type = "modulation"
frequency_Hz = 300.0
amplitude_m = 1.1e-8
periods = 20
sample_rate_Hz = 30000
"""


def test_segmented_protocol_parses_and_round_trips(tmp_path):
    import tomllib

    from brushmap.scene import load_scene, scene_from_dict, scene_to_toml

    s = load_scene(_write(tmp_path, "seg.toml", SEGMENTED))
    assert s.features == ("qs_force_N", "hf_amplitude_300Hz_m", "hf_phase_300Hz_rad")
    (m,) = s.protocol.modulations
    assert m.record_s == pytest.approx(20 / 300) and m.n_samples == 2000
    # k_c = 3EI/l³ of the beam equals the measured spring constant
    c = s.cantilever
    EI = c.youngs_modulus_Pa * c.width_m * c.thickness_m**3 / 12
    assert 3 * EI / c.length_m**3 == pytest.approx(0.00973, rel=1e-12)
    back = scene_from_dict(tomllib.loads(scene_to_toml(s)), "back")
    assert back.protocol == s.protocol and back.cantilever == s.cantilever


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (("qs_indentation_m = 500e-9\n", ""), r"measured\.qs_indentation_m"),
        (('type = "approach"', 'type = "wiggle"'), r"protocol\.segment\[0\]\.type"),
        (("periods = 20", "periods = 20.5"), r"protocol\.segment\[2\]\.periods"),
        (("frequency_Hz = 300.0", "frequency_Hz = 20000.0"), r"segment\[2\]\.frequency_Hz"),
        (('mode = "constant-force"', 'mode = "sideways"'), r"segment\[1\]\.mode"),
        (("setpoint_N = 1.3e-8\n", ""), r"segment\[0\]\.setpoint_N"),
        (("sample_rate_Hz = 2048\n", "sample_rate_Hz = 2048\nspeed = 1\n"), r"segment\[1\]\.speed"),
    ],
)
def test_bad_segments_name_the_key(tmp_path, edit, key):
    from brushmap.scene import load_scene

    text = SEGMENTED.replace(*edit, 1)
    assert text != SEGMENTED
    with pytest.raises(SceneError, match=key):
        load_scene(_write(tmp_path, "bad.toml", text))


def test_two_modulations_at_one_frequency_are_refused(tmp_path):
    from brushmap.scene import load_scene

    dup = SEGMENTED + (
        '[[protocol.segment]]\ntype = "modulation"\nfrequency_Hz = 300.0\n'
        "amplitude_m = 1e-8\nperiods = 10\nsample_rate_Hz = 30000\n"
    )
    with pytest.raises(SceneError, match=r"segment\[3\]\.frequency_Hz.*repeats"):
        load_scene(_write(tmp_path, "dup.toml", dup))
