"""Batched stepping of the cells whose brush switches stage (exact and fixed-step routes).

The piecewise-LTI sampler (:func:`brushmap.forward.system.solve_piecewise`) re-runs
the cells whose stress leaves its initial stage, all of them together, with the
switches located by a batched bracketed Newton. The independent source here is the
per-cell loop it replaced (``solve_piecewise_loop`` of tests/oracles.py, kept verbatim as
the reference: one run at a time, a scalar bracketed Newton per switch, every iterate a
``scipy.linalg.expm`` or the integrator's propagator). Both must give the same
signals to 1e-12 of each signal's range on a dithered ramp across ε_c, a tensile
ramp, a cell that switches back during the hold and the stability matrix's cell
that chatters on σ_c for the whole record.
"""

from __future__ import annotations

import mpmath
import numpy as np
import pytest
import scipy.linalg

from brushmap.forward import exact, system
from brushmap.forward import reference as ref
from brushmap.forward.cantilever import beam_properties, dqm_beam_stable
from brushmap.forward.exact import exact_lti, expm_increments
from brushmap.forward.features import drives
from brushmap.forward.reference import reference
from brushmap.forward.system import Drive, RouteError, state_space
from brushmap.scene import load_scene
from brushmap.studies.stability import DITHER_STEP_M, _dither_cell
from tests.conftest import NORMAL, make_cells
from tests.oracles import RadauPropagator, expm_propagator, solve_piecewise_loop

FC = load_scene("force-clamp")
DR = drives(FC.protocol)[0]  # 8 s at 2 kHz, A = 10 nm at 100 Hz, v = 25 nm/s


# --------------------------------------------------------------------------- the old loop
def _loop_signals(cell, cantilever, drive: Drive, route: str, law=None, **kw):
    """The per-cell loop (``tests.oracles.solve_piecewise_loop``) with the route's
    propagators."""
    if route == "exact":
        one, prop = exact._one_sample, expm_propagator
    else:
        one, h_step, levels = ref._fixed_step(drive, cantilever, 1e-8, None)

        def prop(M):
            return RadauPropagator(M, h_step, levels)

    return solve_piecewise_loop(
        cell, cantilever, drive, dqm_points=kw.get("dqm_points", 9),
        dynamic=kw.get("dynamic", True), quasistatic=kw.get("quasistatic", True),
        max_switches=10**6, route=route, one_sample=one, stage_propagator=prop, law=law,
    )  # fmt: skip


# --------------------------------------------------------------------------- cases
STAGE_CHANGE = dict(NORMAL, brush_stiffness_stage2_N_per_m=0.03, critical_brush_strain=0.0038)
TENSILE = dict(NORMAL, brush_stiffness_stage2_N_per_m=0.03, critical_brush_strain=0.003)
#: a step of 85 nm and a hold (v = 0): stage 2 at the start, back in stage 1 as the cell
#: relaxes (quasi-static stress 3.0 Pa → 2.3 Pa, σ_c = 2.52 Pa crossed at t ≈ 4.1 s)
SWITCH_BACK = dict(NORMAL, brush_stiffness_stage2_N_per_m=0.03, critical_brush_strain=0.0035)


def _hold_drive() -> Drive:
    return Drive(85e-9, 0.0, 10e-9, 100.0, 8.0, 2000.0)


CASES = {
    # name: (cells, drive, law)
    "dithered-ramp": (make_cells(STAGE_CHANGE, dict(STAGE_CHANGE, e0_Pa=300.0)), DR, None),
    "tensile-ramp": (make_cells(TENSILE), Drive(0.0, -25e-9, 10e-9, 100.0, 8.0, 2000.0), None),
    "switch-back-in-hold": (make_cells(SWITCH_BACK), _hold_drive(), None),
    "chattering": (
        make_cells(dict(NORMAL, **_dither_cell())),
        Drive(DITHER_STEP_M, 0.0, 10e-9, 100.0, 8.0, 2000.0),
        None,
    ),
}


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    """max |a − b| over the record relative to b's largest magnitude, worst cell."""
    return float((np.abs(a - b).max(axis=1) / np.abs(b).max(axis=1)).max())


def _signals(sig):
    return {
        "u_dynamic": sig.u_dynamic_m,
        "u_quasistatic": sig.u_quasistatic_m,
        "force_dynamic": sig.force_dynamic_N,
        "force_quasistatic": sig.force_quasistatic_N,
    }


@pytest.mark.parametrize("name", list(CASES))
def test_exact_batched_equals_per_cell_loop(name):
    cells, dr, law = CASES[name]
    new = exact_lti(cells, FC.cantilever, dr, law=law)
    old = _loop_signals(cells, FC.cantilever, dr, "exact", law)
    assert (new.n_switches > 0).all()
    np.testing.assert_array_equal(new.n_switches, old.n_switches)
    for k, v in _signals(new).items():
        assert _rel(v, _signals(old)[k]) <= 1e-12, k
    np.testing.assert_allclose(new.final_force_dynamic_N, old.final_force_dynamic_N, rtol=1e-12)


@pytest.mark.parametrize("name", ["dithered-ramp", "switch-back-in-hold"])
def test_fixed_step_batched_equals_per_cell_loop(name):
    """The fixed-step Radau route (its own sub-step propagator R(hM)^q R(rM), no semigroup)."""
    cells, dr, law = CASES[name]
    new = reference(cells, FC.cantilever, dr, method="fixed", law=law)
    old = _loop_signals(cells, FC.cantilever, dr, "reference-fixed", law)
    np.testing.assert_array_equal(new.n_switches, old.n_switches)
    for k, v in _signals(new).items():
        assert _rel(v, _signals(old)[k]) <= 1e-12, k


def test_n21_agrees_with_the_loop_on_accurate_sub_steps():
    """At N = 21 the per-cell loop's sub-sample e^{Mτ} (scipy, unbalanced: 2e-10 of the
    largest entry off a 50-digit expm) moves its signals by 2e-12; the same loop with
    :func:`expm_increments` for them agrees with the batched route to 1e-12."""
    cells, dr, _ = CASES["dithered-ramp"]
    new = exact_lti(cells, FC.cantilever, dr, dqm_points=21)

    def prop(M):
        eye = np.eye(M.shape[0])
        return lambda tau: expm_increments((M * tau)[None])[0] + eye

    old = solve_piecewise_loop(
        cells, FC.cantilever, dr, dqm_points=21, dynamic=True, quasistatic=True,
        max_switches=10**6, route="exact", one_sample=exact._one_sample, stage_propagator=prop,
    )  # fmt: skip
    np.testing.assert_array_equal(new.n_switches, old.n_switches)
    for k, v in _signals(new).items():
        assert _rel(v, _signals(old)[k]) <= 1e-12, k


@pytest.mark.parametrize(("dynamic", "quasistatic"), [(True, False), (False, True)])
def test_single_run_equals_per_cell_loop(dynamic, quasistatic):
    """Only the dynamic or only the quasi-static run: the hold cell starts in stage 2 and
    its quasi-static run switches back to stage 1 once."""
    cells, dr, law = CASES["switch-back-in-hold"]
    kw = dict(dynamic=dynamic, quasistatic=quasistatic)
    new = exact_lti(cells, FC.cantilever, dr, law=law, **kw)
    old = _loop_signals(cells, FC.cantilever, dr, "exact", law, **kw)
    np.testing.assert_array_equal(new.n_switches, old.n_switches)
    if quasistatic:
        assert list(new.n_switches) == [1]
        sig = new.force_quasistatic_N[0] / beam_properties(FC.cantilever).contact_area_m2
        sc = cells.stage_operators().critical_stress_Pa[0]
        assert sig[1] > sc > sig[-1]
    for k, v in _signals(new).items():
        if k.endswith("dynamic" if dynamic else "quasistatic"):
            assert _rel(v, _signals(old)[k]) <= 1e-12, k


def test_tensile_ramp_reaches_the_tensile_stage():
    """The pulling ramp crosses −σ_ct (the symmetric law): the stress goes below it."""
    cells, dr, law = CASES["tensile-ramp"]
    sig = exact_lti(cells, FC.cantilever, dr, dynamic=False)
    sct = cells.stage_operators().tensile_critical_stress_Pa[0]
    stress = sig.force_quasistatic_N[0] / beam_properties(FC.cantilever).contact_area_m2
    assert stress.min() < -sct and list(sig.n_switches) == [1]


def test_a_cell_does_not_depend_on_its_batch():
    """Each switching cell alone gives its signals in a batch with others (to rounding)."""
    cells = make_cells(
        NORMAL,
        STAGE_CHANGE,
        TENSILE,
        dict(STAGE_CHANGE, e0_Pa=300.0),
        dict(NORMAL, **_dither_cell()),
    )
    dr = Drive(DITHER_STEP_M, 25e-9, 10e-9, 100.0, 2.0, 2000.0)
    batch = exact_lti(cells, FC.cantilever, dr)
    assert (batch.n_switches[1:] > 0).all()
    for i in range(cells.n_cells):
        one = exact_lti(cells.take(np.array([i])), FC.cantilever, dr)
        assert one.n_switches[0] == batch.n_switches[i]
        for k, v in _signals(one).items():
            assert _rel(v, _signals(batch)[k][i : i + 1]) <= 1e-15, (i, k)


def test_too_many_switches_raise_a_route_error_naming_the_cell():
    cells = make_cells(NORMAL, dict(NORMAL, **_dither_cell()))
    dr = CASES["chattering"][1]
    with pytest.raises(RouteError, match=r"exact route: cell 1 \(dyn run\): more than 100 stage"):
        exact_lti(cells, FC.cantilever, dr, max_switches=100)
    with pytest.raises(RouteError, match=r"reference-fixed route: cell 1 \(dyn run\): more than"):
        reference(cells, FC.cantilever, dr, method="fixed", max_switches=100)


def test_chattering_within_a_sample_raises_a_route_error(monkeypatch):
    """The guard on switches within one sample (16; here lowered to 0 to reach it)."""
    monkeypatch.setattr(system, "MAX_SWITCHES_PER_SAMPLE", 0)
    cells, dr, law = CASES["tensile-ramp"]
    with pytest.raises(RouteError, match=r"cell 0 \(dyn run\): more than 0 stage switches within"):
        exact_lti(cells, FC.cantilever, dr)


# --------------------------------------------------------------------------- e^{Mτ}
def _stage_matrices(n: int, cantilever=None, cell=STAGE_CHANGE) -> np.ndarray:
    cells = make_cells(cell)
    bp = beam_properties(cantilever or FC.cantilever)
    sysm = state_space(cells, cells.stage_operators(), bp, dqm_beam_stable(n), DR.omega)
    return sysm.M[:2, 0]


def _balanced(A: np.ndarray) -> np.ndarray:
    """A diagonal similarity by powers of 2 (as the switch search balances its matrices)."""
    _, (sca, _) = scipy.linalg.matrix_balance(A[0], permute=False, separate=True)
    return A / sca[:, None] * sca[None, :]


def _taus(M: np.ndarray, seed: int) -> np.ndarray:
    """Mτ for τ ∈ (0, h] (24 random and h) of each stage matrix, stacked."""
    h = 1.0 / DR.sample_rate_Hz
    tau = np.append(h * np.random.default_rng(seed).random(24), h)
    return (M[:, None] * tau[None, :, None, None]).reshape(-1, *M.shape[1:])


@pytest.mark.parametrize(
    ("n", "cantilever", "cell"),
    [
        (9, None, STAGE_CHANGE),
        (21, None, STAGE_CHANGE),
        (41, None, STAGE_CHANGE),
        (9, FC.cantilever.__class__(quality_factor=0.5), STAGE_CHANGE),
        (9, FC.cantilever.__class__(damping_N_s_per_m2=0.0), STAGE_CHANGE),
        (9, None, dict(STAGE_CHANGE, alpha_per_s=1e4)),
    ],
    ids=["N9", "N21", "N41", "Q0.5", "gamma0", "alpha1e4"],
)
def test_expm_increments_agrees_with_scipy(n, cantilever, cell):
    """e^{Mτ} of balanced stage matrices over τ ∈ (0, h] against ``scipy.linalg.expm``,
    relative to the largest entry (the difference is scipy's error, next test)."""
    A = _balanced(_taus(_stage_matrices(n, cantilever, cell), n))
    got = expm_increments(A) + np.eye(A.shape[-1])
    want = scipy.linalg.expm(A)
    err = np.abs(got - want).max(axis=(1, 2)) / np.abs(want).max(axis=(1, 2))
    assert err.max() < 1e-10, err.max()


@pytest.mark.parametrize(
    ("n", "balance", "bound"), [(9, False, 1e-12), (9, True, 1e-12), (21, True, 1e-12)]
)
def test_expm_increments_is_closer_to_50_digits_than_scipy(n, balance, bound):
    """At the τ where expm_increments and scipy differ most (1e-11 … 2e-10 of the largest
    entry), ``mpmath.expm`` at 50 digits sides with expm_increments: the increment form
    keeps the precision of the slow modes."""
    A = _taus(_stage_matrices(n), n)
    A = _balanced(A) if balance else A
    got = expm_increments(A) + np.eye(A.shape[-1])
    sp = scipy.linalg.expm(A)
    w = int(np.argmax(np.abs(got - sp).max(axis=(1, 2))))
    with mpmath.workdps(50):
        ex = np.array(mpmath.expm(mpmath.matrix(A[w].tolist())).tolist(), dtype=float)
    scale = np.abs(ex).max()
    e_ours = np.abs(got[w] - ex).max() / scale
    e_scipy = np.abs(sp[w] - ex).max() / scale
    assert e_ours < bound and e_ours < e_scipy, (e_ours, e_scipy)


def test_expm_increments_of_zero_and_of_a_rotation():
    """e^0 − I = 0; e^{[[0, θ], [−θ, 0]]} is the rotation by θ (a closed form)."""
    assert np.array_equal(expm_increments(np.zeros((3, 4, 4))), np.zeros((3, 4, 4)))
    th = np.array([1e-9, 0.3, 5.0, 300.0])
    A = np.zeros((4, 2, 2))
    A[:, 0, 1], A[:, 1, 0] = th, -th
    R = expm_increments(A) + np.eye(2)
    tol = 1e-14 * np.maximum(1, th)
    assert (np.abs(R[:, 0, 0] - np.cos(th)) <= tol).all()
    assert (np.abs(R[:, 0, 1] - np.sin(th)) <= tol).all()
    assert (np.abs(R[:, 1, 0] + np.sin(th)) <= tol).all()


def test_switching_on_a_barely_damped_beam_is_refused_not_answered_wrong():
    """Above SWITCHING_MAX_Q the ringing crosses σ_c within a sample (1e-3 error measured
    at Q = 1e5 against 64x finer sampling): the exact route refuses, naming the cell."""
    from brushmap.forward.cell import CellParams
    from brushmap.forward.features import scene_features
    from brushmap.forward.system import SWITCHING_MAX_Q, RouteError
    from brushmap.scene import load_scene

    cell = CellParams.from_arrays(
        brush_density_per_m2=300e12,
        brush_stiffness_N_per_m=0.01,
        brush_length_m=2.4e-6,
        brush_stiffness_stage2_N_per_m=0.03,
        critical_brush_strain=0.0038,
        area_ratio=1e-4,
        cell_length_m=8e-6,
        e0_Pa=230.0,
        e1_Pa=210.0,
        alpha_per_s=0.125,
    )
    scene = load_scene("force-clamp")
    ok = scene_features(scene.with_cantilever(quality_factor=1e4), cell, "exact")
    assert all(np.isfinite(v).all() for v in ok.values())
    with pytest.raises(RouteError, match=r"cell 0 switches brush stage.*Q = 1e\+05"):
        scene_features(scene.with_cantilever(quality_factor=1e5), cell, "exact")
    assert 1e4 < SWITCHING_MAX_Q < 1e5


def test_auto_gives_nan_and_a_note_for_a_cell_no_route_serves():
    """Under auto a cell refused by steady *and* exact gets NaN features, noted; the other
    cells of its batch keep their exact features (never a silent NaN, never a lost batch)."""
    from brushmap.data.synthetic.population import features_table
    from brushmap.forward.cell import CellParams
    from brushmap.forward.features import scene_features
    from brushmap.scene import load_scene

    kw = dict(
        brush_density_per_m2=300e12,
        brush_stiffness_N_per_m=0.01,
        brush_length_m=2.4e-6,
        area_ratio=1e-4,
        cell_length_m=8e-6,
        e0_Pa=230.0,
        e1_Pa=210.0,
        alpha_per_s=0.125,
    )
    cells = CellParams.from_arrays(
        **kw,
        brush_stiffness_stage2_N_per_m=np.array([0.01, 0.03]),
        critical_brush_strain=np.array([np.inf, 0.0038]),
    )
    scene = load_scene("force-clamp").with_cantilever(quality_factor=1e5)
    ft = features_table(scene, cells, route="auto")
    assert ft.plan.split() == {"exact": 2}
    alone = scene_features(scene, cells.take([0]), "exact")
    for k, v in ft.features.items():
        assert v[0] == alone[k][0] and np.isnan(v[1]), k
    assert any("refused by the exact route" in n for n in ft.notes)
