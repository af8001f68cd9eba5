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
