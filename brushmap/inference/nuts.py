"""A batched No-U-Turn sampler: many independent chains advanced together in NumPy.

Every chain (one per cell and chain index) has its own step size and diagonal
mass matrix, adapted as Stan does (dual averaging of the step size towards
``target_accept``; windowed estimates of the diagonal metric with Stan's
regularisation, windows 75/25…/50 scaled down for short warm-ups), and its own
tree. The chains only share the *calls* of the log density: each leapfrog
step evaluates the density and gradient of all still-active chains in one
vectorised call, so the Python overhead is paid per step, not per cell.

The transition is Stan's multinomial NUTS (Betancourt 2017, "A conceptual
introduction to Hamiltonian Monte Carlo", App. A): trajectories are doubled in
a random direction; a new subtree of 2ʲ states is kept only if no state in it
diverged (energy error > ``max_energy_error``) and no balanced sub-tree of it
makes a U-turn (the generalised criterion on p♯ = M⁻¹p, with Stan's two extra
checks across the halves of every merge); within a subtree the proposal is
drawn with probability ∝ e^{−H}, across the top-level merge by biased
progressive sampling. The recursion of the reference algorithm stops building a
subtree as soon as one of its halves fails; here the whole subtree is built
for every active chain (all chains step together) and the failure is found
afterwards — the same accepted states with the same probabilities, some steps
computed and thrown away (stopping each chain at its first failure saved ~5 %
of the gradients but measured slower, 62 vs 57 µs per cell and iteration, from
the per-step bookkeeping). The reported ``n_steps``, the acceptance statistic
and the divergence flag count only the states the recursion would have built.

Decision: this is the default sampler of ``brushmap infer`` (``--method nuts``):
per-cell nutpie runs cost ~0.2 s a cell, mostly the per-call overhead of a
4-parameter model; batching the same log density over cells costs ≈ 1 µs per
chain and gradient. ``--method nutpie`` keeps the per-cell nutpie route as a
cross-check (the tests compare the two).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np

__all__ = ["ChainStreams", "NutsSettings", "NutsTrace", "adaptation_windows", "sample_nuts"]

#: ``f(x, rows) -> (logp, grad)``: log density (b,) and gradient (b, d) of the
#: chains ``rows`` (indices into the batch) at positions ``x`` (b, d).
LogpGrad = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _mix(z: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser (a bijection of uint64 with good avalanche)."""
    z = z ^ (z >> np.uint64(30))
    z = z * _M1
    z = z ^ (z >> np.uint64(27))
    z = z * _M2
    return z ^ (z >> np.uint64(31))


class ChainStreams:
    """Counter-based random numbers, one independent stream per chain.

    Every number is a hash of (chain key, phase, iteration, slot), so what a
    chain draws does not depend on which other chains share its batch, on the
    batch size or on how long the other chains' trees grow: a cell sampled
    alone, in a chunk or in a whole map gets the same draws (decision: this is
    what makes batched results independent of chunking and scheduler).
    """

    def __init__(self, keys: np.ndarray) -> None:
        self.keys = np.asarray(keys, dtype=np.uint64)

    @classmethod
    def from_seed(cls, seed: int, cell_index: np.ndarray, chains: int) -> ChainStreams:
        """Streams of chains (cell i, chain c) at batch row i·chains + c."""
        with np.errstate(over="ignore"):
            base = _mix(np.uint64(int(seed) & 0xFFFFFFFFFFFFFFFF) + _GOLDEN)
            cell = np.asarray(cell_index, dtype=np.uint64)
            ch = np.arange(chains, dtype=np.uint64)
            keys = _mix(base ^ _mix((cell[:, None] + np.uint64(1)) * _GOLDEN + ch[None, :]))
        return cls(keys.reshape(-1))

    def uniform(self, rows: np.ndarray, phase: int, it: int, slot: int, n: int) -> np.ndarray:
        """(len(rows), n) uniforms in (0, 1) at slots ``slot`` … ``slot + n − 1``.

        Number j of row r is ((mix(key_r ⊕ mix(w + j·φ)) >> 11) + ½)·2⁻⁵³ with the
        counter word w = (phase, it, slot) and φ the golden-ratio constant
        (:func:`_uniform_rows`, a numba loop equal to the NumPy expression).
        """
        word = ((phase << 40) | (it << 12) | slot) & 0xFFFFFFFFFFFFFFFF
        return _uniform_rows(self.keys[rows], np.uint64(word), int(n))

    def normal(self, rows: np.ndarray, phase: int, it: int, slot: int, n: int) -> np.ndarray:
        """(len(rows), n) standard normals (Box–Muller on the 2n uniforms of
        :meth:`uniform`: √(−2 log u_j) cos(2π u_{n+j}))."""
        word = ((phase << 40) | (it << 12) | slot) & 0xFFFFFFFFFFFFFFFF
        return _normal_rows(self.keys[rows], np.uint64(word), int(n))


@numba.njit(cache=True, nogil=True, inline="always")
def _mix1(z):
    z = z ^ (z >> np.uint64(30))
    z = z * np.uint64(0xBF58476D1CE4E5B9)
    z = z ^ (z >> np.uint64(27))
    z = z * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@numba.njit(cache=True, nogil=True, inline="always")
def _u(key, word, j):
    g = np.uint64(0x9E3779B97F4A7C15)
    v = _mix1(key ^ _mix1(word + np.uint64(j) * g))
    return (np.float64(v >> np.uint64(11)) + 0.5) * 1.1102230246251565e-16


@numba.njit(cache=True, nogil=True)
def _uniform_rows(keys, word, n):
    out = np.empty((keys.shape[0], n))
    for r in range(keys.shape[0]):
        for j in range(n):
            out[r, j] = _u(keys[r], word, j)
    return out


@numba.njit(cache=True, nogil=True)
def _normal_rows(keys, word, n):
    out = np.empty((keys.shape[0], n))
    for r in range(keys.shape[0]):
        for j in range(n):
            u1 = _u(keys[r], word, j)
            u2 = _u(keys[r], word, n + j)
            out[r, j] = np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)
    return out


@dataclass(frozen=True)
class NutsSettings:
    """Sampler settings (defaults as in Stan/PyMC, warm-up shorter: the target is
    whitened per cell before sampling)."""

    draws: int = 500
    tune: int = 300
    target_accept: float = 0.8
    max_depth: int = 10
    max_energy_error: float = 1000.0
    init_buffer: int = 75
    term_buffer: int = 50
    base_window: int = 25
    gamma: float = 0.05
    t0: float = 10.0
    kappa: float = 0.75

    def __post_init__(self) -> None:
        for name, lo in (("draws", 1), ("tune", 0), ("max_depth", 1)):
            v = getattr(self, name)
            if int(v) != v or v < lo:
                raise ValueError(f"NUTS {name} = {v!r}: must be an integer ≥ {lo}")
        if not 0.0 < self.target_accept < 1.0:
            raise ValueError(f"target_accept = {self.target_accept!r}: must be in (0, 1)")


@dataclass
class NutsTrace:
    """Draws (after warm-up) of B chains.

    ``position`` (B, draws, d); ``logp``, ``energy``, ``step_size``,
    ``accept`` (B, draws) float; ``n_steps``, ``depth`` (B, draws) int;
    ``diverging`` (B, draws) bool; ``tune_divergences`` (B,) divergences during
    warm-up; ``inv_mass`` (B, d) the adapted metric; ``n_gradients`` the
    gradient evaluations computed (all chains, warm-up included).
    """

    position: np.ndarray
    logp: np.ndarray
    energy: np.ndarray
    step_size: np.ndarray
    accept: np.ndarray
    n_steps: np.ndarray
    depth: np.ndarray
    diverging: np.ndarray
    tune_divergences: np.ndarray
    inv_mass: np.ndarray
    n_gradients: int


def adaptation_windows(
    tune: int, init: int = 75, term: int = 50, base: int = 25
) -> list[tuple[int, int]]:
    """Stan's slow metric windows: (first, end) iteration indices, end exclusive.

    With fewer than 20 warm-up iterations there is no metric adaptation; when
    ``init + base + term`` exceeds ``tune`` the buffers become 15 % and 10 % of
    it; windows double from ``base``; the last window is stretched to end where
    the terminal buffer starts.
    """
    if tune < 20:
        return []
    if init + base + term > tune:
        init = int(0.15 * tune)
        term = int(0.1 * tune)
        base = tune - init - term
    out: list[tuple[int, int]] = []
    start, size = init, base
    stop = tune - term
    while start < stop:
        end = start + size
        if end + 2 * size > stop:
            end = stop
        out.append((start, end))
        start, size = end, 2 * size
    return out


class _DualAveraging:
    """Stan's step-size adaptation, one state per chain."""

    def __init__(self, eps: np.ndarray, s: NutsSettings) -> None:
        self.s = s
        self.restart(eps)

    def restart(self, eps: np.ndarray) -> None:
        self.mu = np.log(10.0 * eps)
        self.s_bar = np.zeros_like(eps)
        self.x_bar = np.zeros_like(eps)
        self.count = 0

    def update(self, accept: np.ndarray) -> np.ndarray:
        s = self.s
        self.count += 1
        a = np.minimum(np.where(np.isfinite(accept), accept, 0.0), 1.0)
        eta = 1.0 / (self.count + s.t0)
        self.s_bar = (1 - eta) * self.s_bar + eta * (s.target_accept - a)
        x = self.mu - self.s_bar * np.sqrt(self.count) / s.gamma
        w = self.count ** (-s.kappa)
        self.x_bar = (1 - w) * self.x_bar + w * x
        return np.exp(x)

    def final(self) -> np.ndarray:
        return np.exp(self.x_bar)


def _kinetic(p: np.ndarray, inv_mass: np.ndarray) -> np.ndarray:
    return 0.5 * np.einsum("...d,...d->...", p * inv_mass, p)


def _evaluate(f: LogpGrad, x: np.ndarray, rows: np.ndarray):
    """Log density and gradient; a non-finite value becomes −∞ with zero gradient."""
    with np.errstate(all="ignore"):
        lp, g = f(x, rows)
    lp = np.asarray(lp, dtype=np.float64)
    g = np.asarray(g, dtype=np.float64)
    bad = ~(np.isfinite(lp) & np.isfinite(g).all(axis=-1) & np.isfinite(x).all(axis=-1))
    if bad.any():
        lp = np.where(bad, -np.inf, lp)
        g = np.where(bad[:, None], 0.0, g)
    return lp, g


def _init_step_size(f, x, lp, g, eps, inv_mass, R: ChainStreams, call: int, n_max: int = 40):
    """Stan's heuristic: double or halve ε until one leapfrog step's acceptance
    crosses 0.8 (all chains at once; chains that are done drop out)."""
    eps = eps.copy()
    B, d = x.shape
    direction = None
    active = np.arange(B)
    for loop in range(n_max):
        if active.size == 0:
            break
        p = R.normal(active, 1, call * 64 + loop, 0, d) / np.sqrt(inv_mass[active])
        e = eps[active]
        im = inv_mass[active]
        h0 = -lp[active] + _kinetic(p, im)
        p1 = p + 0.5 * e[:, None] * g[active]
        x1 = x[active] + e[:, None] * im * p1
        lp1, g1 = _evaluate(f, x1, active)
        p1 = p1 + 0.5 * e[:, None] * g1
        dh = h0 - (-lp1 + _kinetic(p1, im))
        dh = np.where(np.isfinite(dh), dh, -np.inf)
        up = dh > np.log(0.8)
        if direction is None:
            direction = np.where(up, 1, -1)
        dirs = direction[active]
        stop = np.where(dirs == 1, ~up, up)
        grow = ~stop
        eps[active[grow]] = np.where(dirs[grow] == 1, 2.0 * e[grow], 0.5 * e[grow])
        active = active[grow]
    return np.clip(eps, 1e-10, 1e7)


@numba.njit(cache=True, nogil=True)
def _subtree_start(act, fwd, eps, inv_mass, rq, rpm, rg, lq, lpm, lg):
    """Start state of the new subtree of chains ``act``: the right end going
    forward (ε > 0) or the left end going backward (ε < 0); copies."""
    a = act.shape[0]
    d = rq.shape[1]
    q = np.empty((a, d))
    pm = np.empty((a, d))
    g = np.empty((a, d))
    im = np.empty((a, d))
    e = np.empty(a)
    for c in range(a):
        b = act[c]
        e[c] = eps[b] if fwd[c] else -eps[b]
        for i in range(d):
            im[c, i] = inv_mass[b, i]
            if fwd[c]:
                q[c, i], pm[c, i], g[c, i] = rq[b, i], rpm[b, i], rg[b, i]
            else:
                q[c, i], pm[c, i], g[c, i] = lq[b, i], lpm[b, i], lg[b, i]
    return q, pm, g, e, im


@numba.njit(cache=True, nogil=True)
def _half_kick_drift(q, pm, g, e, im) -> None:
    """First half of a leapfrog step, in place: p ← p + ½εg, q ← q + εM⁻¹p."""
    for r in range(q.shape[0]):
        for i in range(q.shape[1]):
            pm[r, i] += 0.5 * e[r] * g[r, i]
            q[r, i] += e[r] * im[r, i] * pm[r, i]


@numba.njit(cache=True, nogil=True)
def _kick_store(lp, g, q, pm, e, Q, P, G, LP, k):
    """Second half of a leapfrog step and the store of state k of the subtree.

    As :func:`_evaluate`: a non-finite log density, gradient or position becomes
    log density −∞ with zero gradient (a divergent state). Then p ← p + ½εg and
    (q, p, g, log p) go to column k of Q, P, G, LP. Returns the gradient.
    """
    B, d = q.shape
    gout = np.empty((B, d))
    for r in range(B):
        ok = np.isfinite(lp[r])
        for i in range(d):
            ok = ok and np.isfinite(g[r, i]) and np.isfinite(q[r, i])
        LP[r, k] = lp[r] if ok else -np.inf
        for i in range(d):
            gi = g[r, i] if ok else 0.0
            gout[r, i] = gi
            pm[r, i] += 0.5 * e[r] * gi
            Q[r, k, i] = q[r, i]
            P[r, k, i] = pm[r, i]
            G[r, k, i] = gi
    return gout


@numba.njit(cache=True, nogil=True)
def _crit(im, pa, pb, rho) -> bool:
    """No U-turn between momenta pa, pb (raw) with summed momentum rho: p♯·ρ > 0 at both."""
    sa = 0.0
    sb = 0.0
    for i in range(rho.shape[0]):
        sa += im[i] * pa[i] * rho[i]
        sb += im[i] * pb[i] * rho[i]
    return sa > 0.0 and sb > 0.0


@numba.njit(cache=True, nogil=True)
def _merge_subtrees(
    Q, P, G, LP, act, fwd, u, inv_mass, H0, j, max_de,
    lq, lpm, lg, llp, rq, rpm, rg, rlp, rho, log_w, xs, lps, gs, Hs,
    depth, n_leap, sum_acc, diverging, done,
):  # fmt: skip
    """Check the new subtrees of depth ``j`` (states Q, P, G, LP: (a, 2ʲ, …)), draw
    their proposals and merge them into the trees of chains ``act`` (in place).

    Per chain: energy errors; divergence (error > ``max_de``) and the U-turn
    criterion on every balanced sub-tree (with Stan's two extra checks across
    the halves); the states the recursive algorithm would have built (up to the
    first failure) for the acceptance statistic; for a valid subtree the
    multinomial draw inside it, the biased progressive draw across the merge,
    the top-level criterion and the new tree end.
    """
    n = Q.shape[1]
    d = Q.shape[2]
    H = np.empty(n)
    fail = np.empty(n, dtype=np.bool_)
    cum = np.empty((n + 1, d))  # prefix sums of the momenta
    t1 = np.empty(d)
    ib = np.empty(d)
    ie = np.empty(d)
    fb = np.empty(d)
    fe = np.empty(d)
    ri = np.empty(d)
    rf = np.empty(d)
    for c in range(act.shape[0]):
        b = act[c]
        im = inv_mass[b]
        Pc = P[c]
        h0 = H0[b]
        for i in range(d):
            cum[0, i] = 0.0
        for k in range(n):
            kin = 0.0
            for i in range(d):
                kin += 0.5 * im[i] * Pc[k, i] * Pc[k, i]
                cum[k + 1, i] = cum[k, i] + Pc[k, i]
            h = -LP[c, k] + kin
            H[k] = h if np.isfinite(h) else np.inf
            fail[k] = H[k] - h0 > max_de
        size = 2
        while size <= n:
            half = size // 2
            for s0 in range(0, n, size):
                m0 = s0 + half
                e = s0 + size - 1
                # whole block; left half + first state of the right; right half + last of the left
                for i in range(d):
                    t1[i] = cum[s0 + size, i] - cum[s0, i]
                ok = _crit(im, Pc[s0], Pc[e], t1)
                if ok:
                    for i in range(d):
                        t1[i] = cum[m0, i] - cum[s0, i] + Pc[m0, i]
                    ok = _crit(im, Pc[s0], Pc[m0], t1)
                if ok:
                    for i in range(d):
                        t1[i] = cum[s0 + size, i] - cum[m0, i] + Pc[m0 - 1, i]
                    ok = _crit(im, Pc[m0 - 1], Pc[e], t1)
                if not ok:
                    fail[e] = True
            size *= 2
        first = n - 1
        valid = True
        for k in range(n):
            if fail[k]:
                first = k
                valid = False
                break
        acc = 0.0
        for k in range(first + 1):
            de = H[k] - h0
            acc += 1.0 if de <= 0.0 else np.exp(-de)
        sum_acc[b] += acc
        n_leap[b] += first + 1
        if H[first] - h0 > max_de:
            diverging[b] = True
        if not valid:
            done[b] = True
            continue
        # multinomial draw inside the subtree, weights e^{H0 − H}
        mx = -np.inf
        for k in range(n):
            mx = max(mx, h0 - H[k])
        tot = 0.0
        for k in range(n):
            tot += np.exp(h0 - H[k] - mx)
        lw_sub = mx + np.log(tot)
        target = u[c, 1] * tot
        run = 0.0
        pick = n - 1
        for k in range(n):
            run += np.exp(h0 - H[k] - mx)
            if run > target:
                pick = k
                break
        if lw_sub > log_w[b] or u[c, 2] < np.exp(lw_sub - log_w[b]):
            xs[b] = Q[c, pick]
            lps[b] = LP[c, pick]
            gs[b] = G[c, pick]
            Hs[b] = H[pick]
        hi = max(log_w[b], lw_sub)
        log_w[b] = hi + np.log(np.exp(log_w[b] - hi) + np.exp(lw_sub - hi))
        depth[b] = j + 1
        # time order: init (backward part) then final (forward part)
        for i in range(d):
            if fwd[c]:
                ib[i], ie[i], fb[i], fe[i] = lpm[b, i], rpm[b, i], Pc[0, i], Pc[n - 1, i]
                ri[i], rf[i] = rho[b, i], cum[n, i]
            else:
                ib[i], ie[i], fb[i], fe[i] = Pc[n - 1, i], Pc[0, i], lpm[b, i], rpm[b, i]
                ri[i], rf[i] = cum[n, i], rho[b, i]
        for i in range(d):
            t1[i] = ri[i] + rf[i]
        persist = _crit(im, ib, fe, t1)
        for i in range(d):
            t1[i] = ri[i] + fb[i]
        persist = persist and _crit(im, ib, fb, t1)
        for i in range(d):
            t1[i] = rf[i] + ie[i]
        persist = persist and _crit(im, ie, fe, t1)
        for i in range(d):
            rho[b, i] = ri[i] + rf[i]
        if fwd[c]:
            rq[b] = Q[c, n - 1]
            rpm[b] = Pc[n - 1]
            rg[b] = G[c, n - 1]
            rlp[b] = LP[c, n - 1]
        else:
            lq[b] = Q[c, n - 1]
            lpm[b] = Pc[n - 1]
            lg[b] = G[c, n - 1]
            llp[b] = LP[c, n - 1]
        if not persist:
            done[b] = True


def _transition(f: LogpGrad, x, lp, g, eps, inv_mass, R: ChainStreams, it: int, s: NutsSettings):
    """One multinomial NUTS transition of every chain (see the module docstring)."""
    B, d = x.shape
    p0 = R.normal(np.arange(B), 2, it, 0, d) / np.sqrt(inv_mass)
    H0 = -lp + _kinetic(p0, inv_mass)
    # tree ends in time order: left (backward) and right (forward)
    lq, lpm, lg, llp = x.copy(), p0.copy(), g.copy(), lp.copy()
    rq, rpm, rg, rlp = x.copy(), p0.copy(), g.copy(), lp.copy()
    rho = p0.copy()
    log_w = np.zeros(B)
    xs, lps, gs, Hs = x.copy(), lp.copy(), g.copy(), H0.copy()
    depth = np.zeros(B, dtype=np.int64)
    n_leap = np.zeros(B, dtype=np.int64)
    sum_acc = np.zeros(B)
    diverging = np.zeros(B, dtype=bool)
    done = np.zeros(B, dtype=bool)
    n_grad = 0
    for j in range(s.max_depth):
        act = np.nonzero(~done)[0]
        if act.size == 0:
            break
        u = R.uniform(act, 2, it, 2 * d + 3 * j, 3)
        fwd = u[:, 0] < 0.5
        q, pm, gg, e1, im = _subtree_start(act, fwd, eps, inv_mass, rq, rpm, rg, lq, lpm, lg)
        n = 2**j
        Q = np.empty((act.size, n, d))
        P = np.empty((act.size, n, d))
        G = np.empty((act.size, n, d))
        LP = np.empty((act.size, n))
        for k in range(n):
            _half_kick_drift(q, pm, gg, e1, im)  # in place: p += ½εg, q += εM⁻¹p
            with np.errstate(all="ignore"):
                lpk, gk = f(q, act)
            lpk = np.asarray(lpk, dtype=np.float64)
            gg = _kick_store(lpk, np.asarray(gk, dtype=np.float64), q, pm, e1, Q, P, G, LP, k)
        n_grad += n * act.size
        _merge_subtrees(
            Q, P, G, LP, act, fwd, u, inv_mass, H0, j, float(s.max_energy_error),
            lq, lpm, lg, llp, rq, rpm, rg, rlp, rho, log_w, xs, lps, gs, Hs,
            depth, n_leap, sum_acc, diverging, done,
        )  # fmt: skip
    accept = sum_acc / np.maximum(n_leap, 1)
    return xs, lps, gs, Hs, depth, n_leap, accept, diverging, n_grad


def sample_nuts(
    f: LogpGrad,
    x0: np.ndarray,
    settings: NutsSettings,
    streams: ChainStreams,
    *,
    step_size0: float | np.ndarray = 0.5,
    inv_mass0: np.ndarray | None = None,
    tick: Callable[[int], None] | None = None,
) -> NutsTrace:
    """Warm up and sample B independent chains of the batched log density ``f``.

    Parameters
    ----------
    f
        ``f(x, rows)`` → log density (b,) and gradient (b, d) of chains ``rows``
        at ``x`` (b, d); chains are independent (row i's density depends on
        ``x[i]`` only).
    x0
        Initial positions (B, d); each must have a finite log density.
    settings
        :class:`NutsSettings`.
    streams
        One random stream per chain (:class:`ChainStreams`; momenta,
        directions, selections).
    step_size0, inv_mass0
        Initial step size (before Stan's doubling/halving heuristic) and
        diagonal inverse metric (default ones).
    tick
        Called with the iteration index after every iteration (progress).

    Raises
    ------
    ValueError
        If a starting point has a non-finite log density or gradient.
    """
    s = settings
    x = np.array(x0, dtype=np.float64)
    B, d = x.shape
    rows = np.arange(B)
    lp, g = _evaluate(f, x, rows)
    if not np.isfinite(lp).all():
        bad = int(np.nonzero(~np.isfinite(lp))[0][0])
        raise ValueError(f"NUTS: chain {bad} starts at a point with non-finite log density")
    inv_mass = np.ones((B, d)) if inv_mass0 is None else np.array(inv_mass0, dtype=np.float64)
    eps = np.broadcast_to(np.asarray(step_size0, dtype=np.float64), (B,)).copy()
    eps = _init_step_size(f, x, lp, g, eps, inv_mass, streams, 0)
    da = _DualAveraging(eps, s)
    windows = adaptation_windows(s.tune, s.init_buffer, s.term_buffer, s.base_window)
    first = windows[0][0] if windows else s.tune
    last = windows[-1][1] if windows else s.tune
    ends = {e for _, e in windows}
    w_n = 0
    w_mean = np.zeros((B, d))
    w_m2 = np.zeros((B, d))
    tune_div = np.zeros(B, dtype=np.int64)
    D = s.draws
    out = NutsTrace(
        position=np.empty((B, D, d)),
        logp=np.empty((B, D)),
        energy=np.empty((B, D)),
        step_size=np.empty((B, D)),
        accept=np.empty((B, D)),
        n_steps=np.empty((B, D), dtype=np.int64),
        depth=np.empty((B, D), dtype=np.int64),
        diverging=np.empty((B, D), dtype=bool),
        tune_divergences=tune_div,
        inv_mass=inv_mass,
        n_gradients=0,
    )
    n_grad = 0
    n_init = 0
    for it in range(s.tune + D):
        x, lp, g, H, depth, n_leap, acc, div, ng = _transition(
            f, x, lp, g, eps, inv_mass, streams, it, s
        )
        n_grad += ng
        if it < s.tune:
            tune_div += div
            eps = da.update(acc)
            if first <= it < last:
                w_n += 1
                delta = x - w_mean
                w_mean += delta / w_n
                w_m2 += delta * (x - w_mean)
                if it + 1 in ends:
                    var = w_m2 / max(w_n - 1, 1)
                    inv_mass = (w_n / (w_n + 5.0)) * var + 1e-3 * (5.0 / (w_n + 5.0))
                    w_n = 0
                    w_mean[:] = 0.0
                    w_m2[:] = 0.0
                    n_init += 1
                    eps = _init_step_size(f, x, lp, g, eps, inv_mass, streams, n_init)
                    da.restart(eps)
            if it == s.tune - 1:
                eps = da.final()
        else:
            k = it - s.tune
            out.position[:, k] = x
            out.logp[:, k] = lp
            out.energy[:, k] = H
            out.step_size[:, k] = eps
            out.accept[:, k] = acc
            out.n_steps[:, k] = n_leap
            out.depth[:, k] = depth
            out.diverging[:, k] = div
        if tick is not None:
            tick(it)
    out.inv_mass = inv_mass
    out.n_gradients = n_grad
    return out
