"""The curved-tip features as one PyTensor Op: the NumPy forward and its Jacobian.

Why an Op (measured)
--------------------
Under a sphere, cone or pyramid (MODEL.md §10) the likelihood's features are those of
:func:`brushmap.forward.contact_steady.contact_steady_features` (force-clamp, sweep)
or of :func:`brushmap.forward.segmented_steady.segmented_steady_features` with the
Lee–Radok approach (measured protocols). Written over ``pytensor.tensor`` (the
forward's code is xp-generic), their graphs unroll every Runge–Kutta step, Lee–Radok
node and Newton step of the contact: on this machine PyTensor compiled the
force-clamp sphere density in ≈ 31 s and its gradient in ≈ 475 s, and the 11-channel
density of the microrheology map had not finished compiling after 42 min. The column's
graph (closed forms) compiles in seconds and keeps its symbolic gradient.

Here the features of a curved tip are one node: :class:`CurvedTipFeatures` evaluates
the NumPy forward itself (the same function the populations use, so the density and
the forward cannot drift apart) on all rows at once, and returns with the features
their Jacobian with respect to the series moduli (a, g, αᵢ) by central differences.
The perturbed points are stacked into the same vectorised call, so one evaluation
costs one forward call on 7× the rows (≈ 14 µs per row for the force-clamp sphere).
The Op's gradient is the Jacobian-vector product of those outputs, so the compiled
density's gradient is exact calculus on the finite-difference Jacobian: compile time
drops from minutes to seconds (``benchmarks/bench_curved_tip_density.py``).

Accuracy
--------
The step is h = ε^{1/3}·|x| (ε the float64 epsilon; h ≈ 6·10⁻⁶|x|), the optimum of a
central difference: truncation h²f‴/6 and rounding ε f/h are both ≈ 4·10⁻¹¹ in
relative terms for a smooth f. Phase channels (``*_rad``) are differenced on the
circle (the wrapped difference), so a phase near ±π has a finite derivative. NUTS
stays exact under a gradient error: the leapfrog map is reversible and volume
preserving for any position-dependent force, and the acceptance test uses the exact
density (here: the NumPy forward itself), so an error in the gradient costs step size,
never correctness. Measured against a Richardson-extrapolated difference and, on the
column, against PyTensor's symbolic gradient (``tests/inference/test_feature_op.py``).
"""

from __future__ import annotations

import numpy as np
import pytensor.tensor as pt
from pytensor.gradient import grad_undefined
from pytensor.graph.basic import Apply
from pytensor.graph.op import Op

__all__ = ["CurvedTipFeatures", "RELATIVE_STEP", "curved_tip_features", "features_and_jacobian"]

#: Relative central-difference step ε^{1/3} (module docstring)
RELATIVE_STEP = float(np.finfo(np.float64).eps ** (1.0 / 3.0))


def _wrapped(d: np.ndarray) -> np.ndarray:
    return np.mod(d + np.pi, 2.0 * np.pi) - np.pi


def features_and_jacobian(forward, a, g, ai, c, names) -> tuple[dict, dict]:
    """Features (b,) and their Jacobian (b, 3) with respect to (a, g, αᵢ).

    ``forward(a, g, ai, c, names)`` is the NumPy forward (the likelihood's
    :func:`brushmap.inference.steady_pt.series_features` with ``xp=numpy``). One call on
    the 7·b rows (x, x ± h_k e_k for k = 1…3).
    """
    x = np.stack([np.asarray(v, dtype=np.float64) for v in (a, g, ai)])  # (3, b)
    b = x.shape[1]
    h = RELATIVE_STEP * np.maximum(np.abs(x), np.finfo(np.float64).tiny)
    pts = np.repeat(x[:, None, :], 7, axis=1)  # (3, 7, b)
    for k in range(3):
        # x + h exactly representable offsets: the step actually taken is (x+h) − (x−h)
        pts[k, 1 + 2 * k] = x[k] + h[k]
        pts[k, 2 + 2 * k] = x[k] - h[k]
    step = np.stack([pts[k, 1 + 2 * k] - pts[k, 2 + 2 * k] for k in range(3)])  # (3, b)
    flat = pts.reshape(3, 7 * b)
    with np.errstate(all="ignore"):
        f = forward(flat[0], flat[1], flat[2], c, names)
    values, jac = {}, {}
    for name in names:
        v = np.asarray(f[name], dtype=np.float64).reshape(7, b)
        values[name] = v[0]
        cols = []
        for k in range(3):
            d = v[1 + 2 * k] - v[2 + 2 * k]
            if name.endswith("_rad"):
                d = _wrapped(d)
            cols.append(d / step[k])
        jac[name] = np.stack(cols, axis=-1)
    return values, jac


class CurvedTipFeatures(Op):
    """(a, g, αᵢ) vectors → every feature in ``names`` (vectors), then their Jacobians
    (b, 3) — by the NumPy forward (module docstring).

    Parameters
    ----------
    forward
        The NumPy forward ``forward(a, g, ai, constants, names) -> dict`` (a module-level
        function: the Op is pickled with the compiled density).
    constants
        :func:`brushmap.inference.steady_pt.steady_constants` of a curved-tip scene.
    names
        Feature names, in output order.
    """

    __props__ = ("forward", "constants", "names")

    def __init__(self, forward, constants, names) -> None:
        self.forward = forward
        self.constants = constants
        self.names = tuple(names)

    def make_node(self, a, g, ai) -> Apply:
        ins = [pt.as_tensor_variable(v).astype("float64") for v in (a, g, ai)]
        for v in ins:
            if v.ndim != 1:
                raise TypeError("CurvedTipFeatures takes vectors (curved_tip_features flattens)")
        outs = [pt.dvector() for _ in self.names] + [pt.dmatrix() for _ in self.names]
        return Apply(self, ins, outs)

    def perform(self, node, inputs, output_storage) -> None:
        a, g, ai = np.broadcast_arrays(*inputs)
        values, jac = features_and_jacobian(self.forward, a, g, ai, self.constants, self.names)
        n = len(self.names)
        for i, name in enumerate(self.names):
            output_storage[i][0] = values[name]
            output_storage[n + i][0] = jac[name]

    def grad(self, inputs, output_grads):
        n = len(self.names)
        for k in range(n, 2 * n):  # a cost that uses a Jacobian would need 2nd derivatives
            if not _disconnected(output_grads[k]):
                return [
                    grad_undefined(self, i, inputs[i], "the Jacobian outputs have no gradient")
                    for i in range(3)
                ]
        outs = self(*inputs)
        total = pt.zeros((inputs[0].shape[0], 3), dtype="float64")
        for i in range(n):
            if not _disconnected(output_grads[i]):
                total = total + output_grads[i][:, None] * outs[n + i]
        return [total[:, k] for k in range(3)]


def _disconnected(v) -> bool:
    from pytensor.gradient import DisconnectedType

    return isinstance(v.type, DisconnectedType)


def curved_tip_features(forward, a, g, ai, c, names) -> dict:
    """PyTensor features of a curved-tip scene for tensors of any (common) shape, by the
    NumPy ``forward`` (see :class:`CurvedTipFeatures`)."""
    a, g, ai = pt.broadcast_arrays(*(pt.as_tensor_variable(v) for v in (a, g, ai)))
    shape = a.shape
    op = CurvedTipFeatures(forward, c, names)
    outs = op(a.ravel(), g.ravel(), ai.ravel())
    return {name: outs[i].reshape(shape, ndim=a.ndim) for i, name in enumerate(op.names)}
