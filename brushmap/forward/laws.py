"""One registry of the viscoelastic laws: cell laws and relaxation models (nanite pattern).

Every law is a declarative :class:`Law` entry (RHEOS style: its parameters with their
units, bounds and defaults, its relaxation function and its storage/loss moduli side by
side, and what it is) registered once with :func:`register`. Entries are grouped in
*families*, because the same physical law appears in different units:

``cell`` (this module; Pa, the strain over the cell)
    the cell laws of the forward model and of the likelihood: ``sls`` (Eqs. 2-3),
    ``power_law`` (MODEL.md §12), ``brush_sls`` (the brush in series with the SLS,
    Eq. 8, stage 1) and ``brush_power_law`` (the brush in series with the power law).
    Their parameter names, units and bounds are those of the field registry
    (:func:`brushmap.fields.lookup`), their defaults those of the default cell
    (:class:`brushmap.scene.CellDefaults`; the power law has no default cell).
``column`` (N/m, the paper's linear contact)
    the relaxation models fitted to a measured loading history with the column contact
    (``sls``, ``two_relaxation_times``, ``two_stage_brush``), registered by
    :mod:`brushmap.data.afm.relaxation_models`.
``contact`` (Pa, Lee-Radok under the scene's tip)
    ``ting_sls``, ``ting_power_law``, ``ting_two_times``, ``ting_two_stage_brush``,
    registered by :mod:`brushmap.data.afm.relaxation_models`.

The layering decides where the registry lives: ``forward`` may not import ``data``, so
the registry and the cell laws are here and the fitted models (whose forward responses
need the measured loading history) register themselves from the data layer when their
module is imported, as a plug-in does (``register`` refuses a second entry of the same
family and name). The spectrum comparison of a measured sweep
(:mod:`brushmap.data.afm.spectrum_models`) fits the ``cell`` family's ``sls`` and
``power_law`` through their ``storage_loss`` functions.

A law's functions take the parameters as one sequence ``p`` in the order of
:attr:`Law.parameters` (arrays broadcast against each other and against the time or
frequency); they are pure and vectorised.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..fields import lookup
from ..scene import CellDefaults
from . import cell as _cell
from . import power_law as _pl

__all__ = [
    "FAMILIES",
    "Law",
    "Parameter",
    "check_law",
    "get_law",
    "laws",
    "register",
    "unregister",
]

#: The families of :func:`laws` and what their units are.
FAMILIES = {
    "cell": "cell laws of the forward model: moduli in Pa over the cell strain",
    "column": "relaxation models of the column contact: contact stiffnesses in N/m",
    "contact": "relaxation models under the scene's tip (Lee-Radok): moduli in Pa",
}


@dataclass(frozen=True)
class Parameter:
    """One parameter of a law.

    Attributes
    ----------
    name : str
        Identifier, unit in the name (MODEL.md §1).
    unit : str
        Unit (udunits spelling, ``"1"`` for a number).
    description : str
        What it is, with the paper's symbol.
    bounds : tuple of float
        Admissible range ``(lo, hi)`` in natural units (the fits stay inside it).
    default : float or None
        The default cell's value, where there is one.
    """

    name: str
    unit: str
    description: str
    bounds: tuple[float, float] = (0.0, math.inf)
    default: float | None = None

    @classmethod
    def of_field(cls, name: str, default: float | None = None) -> Parameter:
        """The parameter of the field registry's entry ``name`` (unit, range, meaning)."""
        f = lookup(name)
        return cls(name, f.unit, f.description, (float(f.lo), float(f.hi)), default)


@dataclass(frozen=True)
class Law:
    """A declarative viscoelastic law (RHEOS/nanite style).

    Attributes
    ----------
    name : str
        Identifier within its family (e.g. the ``relax_best_model`` value).
    family : str
        One of :data:`FAMILIES`.
    parameters : tuple of Parameter
        Natural parameters, in the order of the parameter sequences ``p``.
    info : str
        What the law is, with the paper's equations.
    relaxation : callable or None
        ``relaxation(t_s, p) -> G(t)`` in the family's modulus unit (None: the law has
        no closed-form relaxation function at every time).
    storage_loss : callable or None
        ``storage_loss(omega_rad_per_s, p) -> (E', E'')`` (None: not defined).
    """

    name: str
    family: str
    parameters: tuple[Parameter, ...]
    info: str
    relaxation: Callable | None = None
    storage_loss: Callable | None = None

    @property
    def n_parameters(self) -> int:
        return len(self.parameters)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    @property
    def units(self) -> dict[str, str]:
        """Unit of every parameter, by name."""
        return {p.name: p.unit for p in self.parameters}

    def defaults(self) -> tuple[float, ...]:
        """The default value of every parameter.

        Raises
        ------
        ValueError
            If a parameter has no default (naming it).
        """
        missing = [p.name for p in self.parameters if p.default is None]
        if missing:
            raise ValueError(f"law {self.family}:{self.name}: no default for {', '.join(missing)}")
        return tuple(float(p.default) for p in self.parameters)


_REGISTRY: dict[tuple[str, str], Law] = {}


def register(law: Law) -> Law:
    """Add ``law`` to the registry and return it (so ``X = register(Law(...))`` works).

    Raises
    ------
    ValueError
        If the family is unknown, the family already holds a law of that name, two
        parameters share a name, a unit is empty, or a bound or default is out of order.
    """
    if law.family not in FAMILIES:
        raise ValueError(
            f"law {law.name!r}: family {law.family!r}; expected one of {', '.join(FAMILIES)}"
        )
    key = (law.family, law.name)
    if key in _REGISTRY:
        raise ValueError(f"law {law.family}:{law.name} is already registered")
    names = law.parameter_names
    if len(set(names)) != len(names):
        raise ValueError(f"law {law.family}:{law.name}: repeated parameter names {names}")
    for p in law.parameters:
        lo, hi = p.bounds
        if not p.unit:
            raise ValueError(f"law {law.family}:{law.name}: parameter {p.name} has no unit")
        if not lo < hi:
            raise ValueError(
                f"law {law.family}:{law.name}: parameter {p.name} bounds {p.bounds}; "
                "expected lo < hi"
            )
        if p.default is not None and not lo <= p.default <= hi:
            raise ValueError(
                f"law {law.family}:{law.name}: parameter {p.name} default {p.default!r} "
                f"outside its bounds {p.bounds}"
            )
    _REGISTRY[key] = law
    return law


def unregister(name: str, family: str = "cell") -> Law:
    """Remove the law ``name`` of ``family`` from the registry and return it.

    Raises
    ------
    ValueError
        If it is not registered.
    """
    law = get_law(name, family)
    del _REGISTRY[(family, name)]
    return law


def laws(family: str | None = None) -> dict[str, Law]:
    """The registered laws of ``family`` by name, in registration order.

    ``family=None`` returns every law keyed ``"family:name"``.
    """
    if family is None:
        return {f"{f}:{n}": law for (f, n), law in _REGISTRY.items()}
    if family not in FAMILIES:
        raise ValueError(f"family {family!r}; expected one of {', '.join(FAMILIES)}")
    return {n: law for (f, n), law in _REGISTRY.items() if f == family}


def get_law(name: str, family: str = "cell") -> Law:
    """The law ``name`` of ``family``.

    Raises
    ------
    ValueError
        Naming the law and the registered names of the family.
    """
    known = laws(family)
    if name not in known:
        raise ValueError(
            f"law {name!r} is not registered in family {family!r} "
            f"(registered: {', '.join(known) or 'none'})"
        )
    return known[name]


def check_law(law: Law, p: Sequence[float] | None = None) -> None:
    """The checks every law passes (as ``sklearn``'s ``check_estimator``; the how-to).

    At the parameters ``p`` (default: :meth:`Law.defaults`): each lies in its bounds;
    the storage and loss moduli are finite on 1e-3 ... 1e4 rad/s and the loss modulus is
    non-negative (a passive material dissipates); the relaxation function is finite,
    non-negative and non-increasing on 1e-3 ... 1e3 s (fading memory).

    Raises
    ------
    ValueError
        Naming the law and the check that failed.
    """
    tag = f"law {law.family}:{law.name}"
    p = law.defaults() if p is None else tuple(float(v) for v in p)
    if len(p) != law.n_parameters:
        raise ValueError(f"{tag}: {len(p)} parameters given, it has {law.n_parameters}")
    for par, v in zip(law.parameters, p, strict=True):
        lo, hi = par.bounds
        if not lo <= v <= hi:
            raise ValueError(f"{tag}: {par.name} = {v!r} outside its bounds {par.bounds}")
    if law.storage_loss is not None:
        w = np.geomspace(1e-3, 1e4, 57)
        e1, e2 = (np.asarray(x, dtype=float) for x in law.storage_loss(w, p))
        if e1.shape != w.shape or e2.shape != w.shape:
            raise ValueError(f"{tag}: storage_loss does not broadcast over the frequencies")
        if not (np.isfinite(e1).all() and np.isfinite(e2).all()):
            raise ValueError(f"{tag}: storage or loss modulus not finite")
        if (e2 < -1e-12 * np.abs(e1).max()).any():
            raise ValueError(f"{tag}: negative loss modulus (not passive)")
    if law.relaxation is not None:
        t = np.geomspace(1e-3, 1e3, 61)
        g = np.asarray(law.relaxation(t, p), dtype=float)
        if g.shape != t.shape or not np.isfinite(g).all() or (g < 0).any():
            raise ValueError(f"{tag}: relaxation function not finite and non-negative")
        if (np.diff(g) > 1e-12 * np.abs(g).max()).any():
            raise ValueError(f"{tag}: relaxation function increases (no fading memory)")


# --------------------------------------------------------------------------- the cell laws
_DEFAULT = CellDefaults()
_SLS_PARAMS = tuple(
    Parameter.of_field(n, getattr(_DEFAULT, n)) for n in ("e0_Pa", "e1_Pa", "alpha_per_s")
)
_PL_PARAMS = tuple(
    Parameter.of_field(n)
    for n in ("power_law_modulus_Pa", "power_law_exponent", "newtonian_viscosity_Pa_s")
)
#: the brush of Eq. 8 (stage 1; the second stage is a switch of operators, not a law)
_BRUSH_NAMES = (
    "brush_density_per_m2",
    "brush_stiffness_N_per_m",
    "brush_length_m",
    "area_ratio",
    "cell_length_m",
)
_BRUSH_PARAMS = tuple(Parameter.of_field(n, getattr(_DEFAULT, n)) for n in _BRUSH_NAMES)


def _series_K(C, kb, lb, lam):
    """K = λE_b (Eqs. 1, 4); ∞ without a brush (the SLS limit, MODEL.md §3)."""
    C, kb, lb, lam = (np.asarray(x, dtype=np.float64) for x in (C, kb, lb, lam))
    with np.errstate(invalid="ignore"):
        return np.where((C > 0) & (lb > 0), lam * _cell.brush_modulus_Pa(C, kb, lb), np.inf)


def _brush_sls_operators(p: Sequence) -> tuple:
    """(p1, q0, q1) of Eq. 8, stage 1, series strain as printed."""
    C, kb, lb, lam, lv, e0, e1, a = p
    return _cell.operators(_series_K(C, kb, lb, lam), e0, e1, a, lb, lv)


def _brush_sls_relaxation(t, p):
    e0i, e1i, ai = _cell.relaxation_parameters(*_brush_sls_operators(p))
    return _cell.relaxation_function_Pa(t, e0i, e1i, ai)


def _brush_pl_storage_loss(w, p):
    C, kb, lb, lam, lv, E0, beta, mu = p
    K = _series_K(C, kb, lb, lam)
    Ev = _pl.complex_modulus_Pa(w, E0, beta, mu)
    E = _pl.series_complex_modulus_Pa(Ev, K, lb, lv)
    return E.real, E.imag


SLS = register(
    Law(
        name="sls",
        family="cell",
        parameters=_SLS_PARAMS,
        info="Standard linear solid (Eqs. 2-3): G(t) = e0 + e1 exp(-alpha t).",
        relaxation=lambda t, p: _cell.relaxation_function_Pa(t, p[0], p[1], p[2]),
        storage_loss=lambda w, p: _cell.sls_storage_loss_modulus_Pa(w, p[0], p[1], p[2]),
    )
)
POWER_LAW = register(
    Law(
        name="power_law",
        family="cell",
        parameters=_PL_PARAMS,
        info=(
            "Power law E(t) = E0 (t/1 s)^-beta plus a Newtonian term mu (MODEL.md §12); "
            "no ODE form (time-domain routes use the Lee-Radok quadrature)."
        ),
        relaxation=lambda t, p: _pl.relaxation_modulus_Pa(t, p[0], p[1]),
        storage_loss=lambda w, p: _pl.storage_loss_modulus_Pa(w, p[0], p[1], p[2]),
    )
)
BRUSH_SLS = register(
    Law(
        name="brush_sls",
        family="cell",
        parameters=(*_BRUSH_PARAMS, *_SLS_PARAMS),
        info=(
            "The brush (Eq. 1, stage 1, K = lambda C k_b l_b) in series with the SLS, "
            "strain over l_b + l_v (Eq. 8 as printed); relaxation Eq. 10, complex "
            "modulus Eq. 12."
        ),
        relaxation=_brush_sls_relaxation,
        storage_loss=lambda w, p: _cell.storage_loss_modulus_Pa(w, *_brush_sls_operators(p)),
    )
)
BRUSH_POWER_LAW = register(
    Law(
        name="brush_power_law",
        family="cell",
        parameters=(*_BRUSH_PARAMS, *_PL_PARAMS),
        info=(
            "The brush (Eq. 1, stage 1) in series with the power law (MODEL.md §12), "
            "E*_cell = r K E_v*/(K + E_v*); no closed-form relaxation function."
        ),
        storage_loss=_brush_pl_storage_loss,
    )
)
