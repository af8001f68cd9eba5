"""Admissible protocols: how far a protocol indents a cell (MODEL.md §4, §10, §11).

Both the paper's column contact and the elastic contact laws are small-strain
theories. A protocol that indents a cell by more than ``[cell]
max_indentation_fraction`` (default 0.2) of l_b + l_v is outside the model: its
features carry a flag, ``design`` ranks only admissible protocols.

The indentation is what the forward routes compute, piezo travel past the contact
minus the lever's deflection: δ = z − F/k (MODEL.md §4: Δd = z − w(l), with the beam's
tip under a tip load quasi-statically w(l) = F/k_c, k_c = 3EI/l³; a measured scene's
lumped lever has its own k). Per scene:

column, force-clamp / sweep / relaxation
    F is the quasi-static closed form
    (:func:`~brushmap.forward.quasistatic.quasistatic_response`, Eqs. 15–18 with the
    ramp), so δ is exact; evaluated on :data:`N_TIMES` points of [0⁺, T].
sphere, cone, pyramid, force-clamp / sweep / relaxation
    the Lee–Radok path of the quasi-static twin, a step z₀ then the ramp v (or a constant
    height) over the record, with the lever in series and the tip's operators
    (:func:`~brushmap.forward.cell.tip_stage_operators`) — the path the features'
    quasi-static channels take (``forward.features._contact_quasistatic``), both brush
    stages included; the largest δ over its TR-BDF2 grid
    (:attr:`~brushmap.forward.lee_radok.LeeRadokPath.max_indentation_m`).
measured (``segmented``) protocol, column
    the exact route's slow response in closed form (``forward.segmented._plan``: the
    approach to its trigger, the pauses at constant height or force, the modulations'
    constant mean height), δ = H − Sσ/k on :data:`N_TIMES` points of every segment and
    at every segment's end.
measured (``segmented``) protocol, sphere, cone, pyramid
    the Lee–Radok path of the same segments: the approach as a ramp that stops at the
    trigger setpoint (or after its duration), a constant-force pause as a creep at the
    setpoint, a constant-height pause and a modulation's mean height as a constant
    height. Unlike the steady route of the features
    (:mod:`brushmap.forward.segmented_steady`, which linearises the modulations at the
    crept indentation δ₀ and serves constant-force pauses only), this path serves any
    order of segments and follows the relaxation at constant height, both stages.

Decisions
---------
* **The dither is not counted.** A modulation or the force-clamp's dithering adds at most
  its amplitude A to δ; the flag is about the operating indentation that the small-strain
  law and the linearisation are taken about, and A ≤ 50 nm is < 0.5 % of l_b + l_v.
* **The largest over the record.** Under a non-decreasing piezo travel the cell creeps
  and δ does not decrease (at constant height F relaxes, at constant force δ creeps), so
  the maximum is δ at the record's end; the grids are a guard, not an approximation.
* **Curved tips use the same ratio.** MODEL.md §11's fraction is the indentation over
  l_b + l_v for every shape (not a contact strain a/R): the limit bounds how much of the
  layer the tip compresses, which is what the linear layer laws assume small.
* **The trigger of a curved approach.** The ramp runs until F reaches the setpoint; it is
  given a bound on its duration from the relaxed elastic law, z ≤ δ_r + F_sp/k with
  c E∞ δ_rⁿ = F_sp (a loading viscoelastic contact carries at least its relaxed force),
  times 1.5; a cell that has not triggered by then is run again with four times the
  bound (twice), and :class:`AdmissibilityError` names a cell that never triggers.

A scene this module does not serve (a segmented protocol whose closed form refuses it,
e.g. a constant-force pause after a modulation) raises
:class:`~brushmap.forward.system.RouteError` or :class:`AdmissibilityError`; callers say
that the flag is not computed.
"""

from __future__ import annotations

import numpy as np

from ..scene import Scene
from .cantilever import beam_properties
from .cell import CellLaw, CellParams, tip_stage_operators
from .quasistatic import quasistatic_response

__all__ = [
    "LEE_RADOK_STEPS",
    "N_TIMES",
    "AdmissibilityError",
    "contact_quasistatic_path",
    "indentation_fraction",
    "max_indentation_m",
]

#: Time points of [0, T] (of every segment) at which a closed-form indentation is evaluated.
N_TIMES = 33
#: TR-BDF2 steps per piece of the Lee–Radok path of a curved tip (the features' default;
#: its error falls as steps⁻², :func:`brushmap.forward.lee_radok.lee_radok_path`).
LEE_RADOK_STEPS = 256
#: Retries of a curved approach that has not triggered within its duration bound.
_TRIGGER_RETRIES = 2


class AdmissibilityError(ValueError):
    """The protocol's indentation is not computed for this scene (the message says why)."""


def max_indentation_m(scene: Scene, cell: CellParams) -> np.ndarray:
    """Largest quasi-static indentation δ = z − F/k of every cell over the protocol [m].

    Parameters
    ----------
    scene : Scene
        Any protocol (force-clamp, sweep, relaxation, segmented) and contact shape.
    cell : CellParams
        The cells (vectorised).

    Returns
    -------
    ndarray
        The largest δ over the record, one value per cell (module docstring: which
        route per scene).

    Raises
    ------
    AdmissibilityError
        A curved approach that never reaches its trigger setpoint.
    RouteError
        A segmented protocol the exact route's closed form refuses (e.g. a brush
        chattering on its critical stress, a constant-force pause after a modulation).
    """
    p = scene.protocol
    column = scene.contact.shape == "column"
    if scene.cell.power_law:
        return _power_law(scene, cell)
    if p.kind == "segmented":
        return _segmented_column(scene, cell) if column else _segmented_curved(scene, cell)
    if not column:
        return _curved(scene, cell)
    bp = beam_properties(scene.cantilever)
    t = np.linspace(0.0, p.record_s, N_TIMES)
    qs = quasistatic_response(
        cell,
        bp,
        t,
        step_m=p.step_m,
        velocity_m_per_s=p.velocity_m_per_s,
        law=CellLaw.of(scene.cell),
    )
    z = p.step_m + p.velocity_m_per_s * t
    dd = z[None, :] - qs.force_N / qs.spring_constant_N_per_m
    return dd.max(axis=1)


def _power_law(scene: Scene, cell: CellParams) -> np.ndarray:
    """A power-law cell on its segmented steady route (MODEL.md §12): the larger of the
    indentation at the trigger and the crept δ₀ at the end of the constant-force pauses
    (:mod:`brushmap.forward.power_law_segmented`). **Decision:** the modulations' mean
    height is held after the pause, where the force relaxes and δ = H − F/k rises by
    less than F_sp/k; that rise is not followed (the route linearises about δ₀). Other
    protocols raise the route's refusal."""
    from .power_law_segmented import power_law_segmented_features
    from .system import RouteError

    if scene.protocol.kind != "segmented":
        raise RouteError(
            "the indentation of a power-law cell is computed on measured (segmented) "
            "protocols only (MODEL.md §12)"
        )
    ex: dict = {}
    power_law_segmented_features(scene, cell, names=[], extras=ex)
    return np.maximum(ex["trigger_indentation_m"], ex["operating_indentation_m"])


def indentation_fraction(scene: Scene, cell: CellParams) -> np.ndarray:
    """Largest indentation over l_b + l_v of every cell (MODEL.md §11); see
    :func:`max_indentation_m`."""
    total = np.asarray(cell.brush_length_m) + np.asarray(cell.cell_length_m)
    return max_indentation_m(scene, cell) / total


def _curved(scene: Scene, cell: CellParams) -> np.ndarray:
    """A curved tip under a step z₀ and a ramp v (or a constant height) over the record:
    the features' quasi-static path (module docstring)."""
    return contact_quasistatic_path(scene, cell).max_indentation_m


def contact_quasistatic_path(scene: Scene, cell: CellParams):
    """The Lee–Radok path of a curved tip's quasi-static twin (a step z₀, then the ramp v
    or a constant height over the record; the lever in series, both brush stages):
    :class:`~brushmap.forward.lee_radok.LeeRadokPath` of the two pieces, for a
    force-clamp, sweep or relaxation scene whose ``[contact]`` is not the column."""
    from .contact import contact_law
    from .lee_radok import PathPiece, lee_radok_path

    p = scene.protocol
    law = contact_law(scene.contact)
    ops = tip_stage_operators(cell, CellLaw.of(scene.cell), curved=True)
    C = 1.0 / beam_properties(scene.cantilever).spring_constant_N_per_m
    T = float(p.record_s)
    pieces = [PathPiece("step", step_m=float(p.step_m))]
    if p.velocity_m_per_s:
        pieces.append(PathPiece("ramp", T, float(p.velocity_m_per_s)))
    else:
        pieces.append(PathPiece("hold_height", T))
    return lee_radok_path(law, ops, C, pieces, steps=LEE_RADOK_STEPS)


def _segmented_column(scene: Scene, cell: CellParams) -> np.ndarray:
    """The exact route's closed-form slow response of a measured protocol (column)."""
    from .segmented import _check_scene, _eval_pieces, _law, _lever_k, _plan

    _check_scene(scene)
    bp = beam_properties(scene.cantilever)
    law = _law(cell, bp, _lever_k(scene))
    plan = _plan(scene, cell, law)
    r = law.S / law.k
    u = np.linspace(0.0, 1.0, N_TIMES)
    best = np.zeros(cell.n_cells)
    for pieces, start, end in zip(plan.pieces, plan.start, plan.end, strict=True):
        t_abs = start[:, None] + (end - start)[:, None] * u[None, :]
        with np.errstate(invalid="ignore", over="ignore"):
            sig = _eval_pieces(pieces, t_abs, "sigma")
            H = _eval_pieces(pieces, t_abs, "height")
        best = np.fmax(best, np.nanmax(H - r * sig, axis=1))
    return best


def _segmented_pieces(scene: Scene, bound_s: np.ndarray | float):
    """The Lee–Radok pieces of a measured protocol (module docstring); ``bound_s`` the
    longest a triggered approach may run."""
    from .lee_radok import PathPiece

    segs = scene.protocol.segments
    app = segs[0]
    if app.type != "approach":
        raise AdmissibilityError(
            f"scene {scene.name!r}: a segmented protocol must start with an approach"
        )
    v = float(app.velocity_m_per_s)
    sp = None if app.setpoint_N is None else float(app.setpoint_N)
    pieces = [
        PathPiece("ramp", float(bound_s) if sp is not None else app.record_s, v, setpoint_N=sp)
    ]
    for k, sg in enumerate(segs[1:], start=1):
        T = float(sg.record_s)
        if not T > 0:
            continue
        if sg.type == "pause" and sg.mode == "constant-force":
            if sp is None:
                raise AdmissibilityError(
                    f"scene {scene.name!r}: segment {k} is a constant-force pause after an "
                    "approach without a setpoint_N (the force it holds is not defined)"
                )
            pieces.append(PathPiece("hold_force", T, setpoint_N=sp))
        elif sg.type in ("pause", "modulation"):
            pieces.append(PathPiece("hold_height", T))
        else:
            raise AdmissibilityError(
                f"scene {scene.name!r}: segment {k} of type {sg.type!r} after the approach; "
                "expected pauses and modulations"
            )
    return pieces


def _segmented_curved(scene: Scene, cell: CellParams) -> np.ndarray:
    """The Lee–Radok path of a measured protocol under a curved tip (module docstring)."""
    from .contact import contact_law
    from .lee_radok import lee_radok_path
    from .lever import lever_spring_constant_N_per_m

    law = contact_law(scene.contact)
    k = lever_spring_constant_N_per_m(scene.cantilever)
    app = scene.protocol.segments[0]
    out = np.full(cell.n_cells, np.nan)
    todo = np.arange(cell.n_cells)
    bound = None
    if app.setpoint_N is not None:
        # the relaxed elastic law's travel to the setpoint, the softest stage (docstring)
        ops = tip_stage_operators(cell, CellLaw.of(scene.cell), curved=True)
        e_inf = np.min(ops.q0_Pa, axis=0)
        F = float(app.setpoint_N)
        d_r = (F / (law.prefactor * e_inf)) ** (1.0 / law.exponent)
        bound = 1.5 * (d_r + F / k) / float(app.velocity_m_per_s)
    for attempt in range(_TRIGGER_RETRIES + 1):
        sub = cell.take(todo)
        ops = tip_stage_operators(sub, CellLaw.of(scene.cell), curved=True)
        b = None if bound is None else float(np.max(bound[todo])) * 4.0**attempt
        path = lee_radok_path(law, ops, 1.0 / k, _segmented_pieces(scene, b), steps=LEE_RADOK_STEPS)
        ok = path.pieces[0].triggered if bound is not None else np.ones(todo.size, dtype=bool)
        out[todo[ok]] = path.max_indentation_m[ok]
        todo = todo[~ok]
        if todo.size == 0:
            return out
    i = int(todo[0])
    raise AdmissibilityError(
        f"cell {i} does not reach the approach's setpoint_N = {app.setpoint_N:g} N within "
        f"{b:.4g} s (the relaxed elastic bound times {1.5 * 4.0**_TRIGGER_RETRIES:g})"
    )
