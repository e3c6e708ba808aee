"""Meta-solvers: pure functions from a payoff matrix to a distribution over its policies.

Every solver takes the antisymmetric payoff matrix ``payoff: (n, n)`` of a symmetric zero-sum
meta-game (``payoff[i, j]`` is what policy i expects against policy j, ``2 w - 1``) and returns a
distribution ``(n,)``. They are collected in ``SOLVERS``; ``solve`` checks the input first.

For such a game the value is 0 and the Nash equilibria are the polytope
``{p in simplex : payoff @ p <= 0}``. ``psro_nash`` returns one point of it (by linear program);
``maxent_nash`` returns its maximum-entropy point, which is unique and unchanged when a policy
is cloned (the Nash averaging of Balduzzi et al. 2018). Both are exact to rounding: the LP only
finds the support, and the weights come from the equalities that hold on it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import linprog
from threadpoolctl import threadpool_limits

from sim.errors import UserError

MetaSolver = Callable[[np.ndarray], np.ndarray]

ANTISYMMETRY_ATOL = 1e-9
SUPPORT_TOL = 1e-9  # a weight above this is in the support
SLACK_TOL = 1e-9  # a best-response gap below -this is strictly slack
EQUILIBRIUM_TOL = 1e-9  # exploitability an accepted equilibrium may have
IPM_TOL = 1e-11  # complementarity and residuals at which the interior-point solve stops
IPM_MAX_ITER = 80
RANK_RTOL = 1e-10  # singular values below this (relative) span the equilibria's null space
NEWTON_TOL = 1e-14  # half the squared Newton decrement at which an inner solve stops
BARRIER_GAP = 1e-10  # entropy sub-optimality the barrier method stops at


def sp(payoff: np.ndarray) -> np.ndarray:
    """Self-play: all weight on the latest policy (the last row)."""
    dist = np.zeros(len(payoff))
    dist[-1] = 1.0
    return dist


def fsp(payoff: np.ndarray) -> np.ndarray:
    """Fictitious self-play: uniform over the whole history."""
    return np.full(len(payoff), 1.0 / len(payoff))


def psro_uniform(payoff: np.ndarray) -> np.ndarray:
    """PSRO with the uniform meta-solver. Over one population it is the same mixture as
    ``fsp``; the methods differ in what they add to the population, not in this mixture."""
    return np.full(len(payoff), 1.0 / len(payoff))


def psro_nash(payoff: np.ndarray) -> np.ndarray:
    """A Nash equilibrium by linear program (``_equilibrium_support``), made exact by solving
    the equalities that hold on its support."""
    with _one_blas_thread():
        dist, _ = _equilibrium_support(payoff)
    return dist


def maxent_nash(payoff: np.ndarray) -> np.ndarray:
    """The maximum-entropy Nash equilibrium.

    Every equilibrium lives on the maximal support S and satisfies ``payoff[S, S] @ p = 0`` and
    ``payoff[j, S] @ p <= 0`` for j outside S. Parametrise the affine part as ``p = p0 + N z``
    and maximise entropy over z with a log barrier for the inequalities (Newton's method in
    the few dimensions of N; none at all when the equilibrium is unique, as it is for a
    generic game).
    """
    with _one_blas_thread():
        dist, support = _equilibrium_support(payoff)
        inside, outside = np.flatnonzero(support), np.flatnonzero(~support)
        start, null_space = _affine_equilibria(payoff, dist, inside)
        if null_space.shape[1] == 0:
            return dist
        weights = _max_entropy(start, null_space, payoff[np.ix_(outside, inside)])
    result = np.zeros(len(payoff))
    result[inside] = weights
    return result / result.sum()


SOLVERS: dict[str, MetaSolver] = {
    "sp": sp,
    "fsp": fsp,
    "psro_uniform": psro_uniform,
    "psro_nash": psro_nash,
    "maxent_nash": maxent_nash,
}


def check_payoff(payoff: object) -> np.ndarray:
    """The payoff matrix as floats, or a ``UserError`` naming what is wrong: not square, a
    non-finite cell (an unplayed matchup), or a pair of cells that break antisymmetry."""
    try:
        matrix = np.asarray(payoff, dtype=float)
    except (TypeError, ValueError) as exc:
        raise UserError(f"payoff matrix must be a list of rows of numbers: {exc}") from exc
    if matrix.ndim != 2 or matrix.shape[0] != matrix.shape[1] or matrix.shape[0] == 0:
        raise UserError(f"payoff matrix must be square and non-empty, got shape {matrix.shape}")
    bad = np.argwhere(~np.isfinite(matrix))
    if len(bad):
        i, j = bad[0]
        raise UserError(
            f"payoff matrix has a non-finite cell [{i}][{j}] = {matrix[i, j]} "
            f"({len(bad)} in all; an unplayed matchup has no win rate)"
        )
    diagonal = np.flatnonzero(np.abs(np.diag(matrix)) > ANTISYMMETRY_ATOL)
    if len(diagonal):
        k = diagonal[0]
        raise UserError(
            f"payoff matrix diagonal [{k}][{k}] = {matrix[k, k]} must be 0 (a policy against itself); "
            "win rates need --win-rates"
        )
    asym = np.abs(matrix + matrix.T)
    if asym.max() > ANTISYMMETRY_ATOL:
        i, j = np.unravel_index(np.argmax(asym), asym.shape)
        raise UserError(
            f"payoff matrix is not antisymmetric: [{i}][{j}] = {matrix[i, j]} but [{j}][{i}] = "
            f"{matrix[j, i]} (need payoff[i][j] == -payoff[j][i])"
        )
    return matrix


def get_solver(name: str) -> MetaSolver:
    try:
        return SOLVERS[name]
    except KeyError:
        raise UserError(f"unknown solver {name!r}; choose one of {', '.join(SOLVERS)}") from None


def solve(name: str, payoff: object) -> np.ndarray:
    """Check the payoff matrix, then run the named meta-solver on it."""
    return get_solver(name)(check_payoff(payoff))


def exploitability(payoff: np.ndarray, dist: np.ndarray) -> float:
    """What a best response gains against ``dist`` over ``dist`` itself: max_i (A p)_i - p A p.
    Zero exactly at a Nash equilibrium."""
    gains = payoff @ dist
    return float(gains.max() - dist @ gains)


def game_value(payoff: np.ndarray) -> float:
    """The value of the meta-game for the row player: what a Nash mixture secures against any
    opponent (0 for an antisymmetric game, up to rounding)."""
    dist = psro_nash(payoff)
    return float((dist @ payoff).min())


def _one_blas_thread() -> threadpool_limits:
    """BLAS threads only slow down matrices this small (and fight over a shared machine)."""
    return threadpool_limits(1, user_api="blas")


def _equilibrium_support(payoff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An equilibrium strictly inside the equilibrium polytope, and its support, which is the
    maximal one (the union of every equilibrium's support).

    A dense interior-point LP solve lands near the analytic centre of the optimal face, which
    has exactly that support; projecting onto the support's equalities makes it exact. If that
    point fails the check, the maximal-support LP (scipy HiGHS) decides instead.
    """
    dist, support = _central_point(payoff)
    if support.any():
        dist = _project(payoff, dist, support)
        if _strictly_inside(payoff, dist, support):
            return dist, support
    dist, support = _max_support_point(payoff)
    projected = _project(payoff, dist, support)
    return (projected if _strictly_inside(payoff, projected, support) else dist), support


def _strictly_inside(payoff: np.ndarray, dist: np.ndarray, support: np.ndarray) -> bool:
    gaps = payoff @ dist
    return bool(
        dist[support].min() > SUPPORT_TOL
        and np.all(gaps[~support] < -SLACK_TOL)
        and exploitability(payoff, dist) < EQUILIBRIUM_TOL
    )


def _central_point(payoff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mehrotra's predictor-corrector on the column player's LP of the shifted game
    ``shifted = payoff + c > 0``: maximise sum(y) s.t. shifted @ y + s = 1, y, s >= 0; then
    q = y / sum(y) is an equilibrium. In standard form x = [y, s], A = [shifted, I]."""
    n = len(payoff)
    shifted = payoff + (np.abs(payoff).max() + 1.0)
    cost = np.concatenate([-np.ones(n), np.zeros(n)])
    rhs = np.ones(n)
    x, z, lam = np.ones(2 * n), np.ones(2 * n), np.zeros(n)
    for _ in range(IPM_MAX_ITER):
        r_primal, r_dual = rhs - _a_mul(shifted, x), cost - _at_mul(shifted, lam) - z
        mu = x @ z / (2 * n)
        if mu < IPM_TOL and max(np.abs(r_primal).max(), np.abs(r_dual).max()) < IPM_TOL:
            break
        ratio = x / z
        normal = (shifted * ratio[:n]) @ shifted.T  # A diag(x / z) A^T: (n, n)
        normal[np.diag_indices(n)] += ratio[n:]
        try:
            newton = _NewtonSystem(shifted, cho_factor(normal), ratio, z, r_primal, r_dual)
        except np.linalg.LinAlgError:
            break
        dx, _, dz = newton.direction(-x * z)
        step_p, step_d = _step_to_boundary(x, dx), _step_to_boundary(z, dz)
        sigma = (((x + step_p * dx) @ (z + step_d * dz)) / (2 * n) / mu) ** 3
        dx, d_lam, dz = newton.direction(sigma * mu - x * z - dx * dz)
        step_p = min(1.0, 0.99 * _step_to_boundary(x, dx))
        step_d = min(1.0, 0.99 * _step_to_boundary(z, dz))
        x, lam, z = x + step_p * dx, lam + step_d * d_lam, z + step_d * dz
    y, reduced_cost = x[:n], z[:n]
    return y / y.sum(), y > reduced_cost


def _a_mul(shifted: np.ndarray, v: np.ndarray) -> np.ndarray:
    n = len(shifted)
    return shifted @ v[:n] + v[n:]


def _at_mul(shifted: np.ndarray, w: np.ndarray) -> np.ndarray:
    return np.concatenate([shifted.T @ w, w])


@dataclass(frozen=True)
class _NewtonSystem:
    """One interior-point iteration's linear system, factored once, solved for two right-hand
    sides (the predictor and the corrector)."""

    shifted: np.ndarray
    factor: tuple[np.ndarray, bool]
    ratio: np.ndarray
    z: np.ndarray
    r_primal: np.ndarray
    r_dual: np.ndarray

    def direction(self, r_comp: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rhs = self.r_primal + _a_mul(self.shifted, self.ratio * self.r_dual - r_comp / self.z)
        d_lam = cho_solve(self.factor, rhs)
        d_z = self.r_dual - _at_mul(self.shifted, d_lam)
        return r_comp / self.z - self.ratio * d_z, d_lam, d_z


def _step_to_boundary(v: np.ndarray, dv: np.ndarray) -> float:
    falling = dv < 0
    return float(min(1.0, np.min(-v[falling] / dv[falling], initial=np.inf)))


def _max_support_point(payoff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An equilibrium with the largest support, strictly slack outside it, and that support.

    The equilibria form the cone {x >= 0 : A x <= 0} up to scale. Maximise sum(t) + sum(u) over
    x >= t, A x <= -u, 0 <= t, u <= 1. By strict complementarity (Goldman-Tucker; the game is
    symmetric, so both players share the equilibrium set) each index k is either in some
    equilibrium's support (t_k can reach 1) or strictly slack in some equilibrium (u_k can),
    never both, and a sum of such equilibria does all at once: the optimum is n.
    """
    n = len(payoff)
    eye, zero = np.eye(n), np.zeros((n, n))
    # variables [x (n), t (n), u (n)]
    cost = np.concatenate([np.zeros(n), -np.ones(2 * n)])
    a_ub = np.block([[-eye, eye, zero], [payoff, zero, eye]])
    bounds = [(0, None)] * n + [(0, 1)] * (2 * n)
    res = linprog(cost, A_ub=a_ub, b_ub=np.zeros(2 * n), bounds=bounds, method="highs")
    if res.status != 0:
        raise RuntimeError(f"maximal-support LP failed: {res.message}")
    x, t = res.x[:n], res.x[n : 2 * n]
    support = t > 0.5
    dist = np.where(support, x, 0.0)
    return dist / dist.sum(), support


def _affine_equilibria(payoff: np.ndarray, dist: np.ndarray, inside: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The nearest point to ``dist[inside]`` on {p : payoff[S, S] p = 0, sum p = 1} and an
    orthonormal basis ``(k, d)`` of that affine set's directions."""
    system = np.vstack([payoff[np.ix_(inside, inside)], np.ones(len(inside))])  # (k + 1, k)
    target = np.zeros(len(inside) + 1)
    target[-1] = 1.0
    u, singular, vt = np.linalg.svd(system)
    rank = int(np.sum(singular > RANK_RTOL * max(1.0, singular[0])))
    residual = system @ dist[inside] - target
    correction = vt[:rank].T @ ((u[:, :rank].T @ residual) / singular[:rank])
    return dist[inside] - correction, vt[rank:].T


def _project(payoff: np.ndarray, dist: np.ndarray, support: np.ndarray) -> np.ndarray:
    inside = np.flatnonzero(support)
    start, _ = _affine_equilibria(payoff, dist, inside)
    projected = np.zeros(len(dist))
    projected[inside] = start
    return projected


def _max_entropy(start: np.ndarray, null_space: np.ndarray, slack_rows: np.ndarray) -> np.ndarray:
    """Maximise -sum p log p over p = start + null_space @ z, keeping slack_rows @ p <= 0, by a
    log-barrier method from the strictly feasible ``start`` (z = 0)."""
    ineq_z = slack_rows @ null_space  # (m, d)
    ineq_0 = slack_rows @ start  # (m,), < 0

    def objective(z: np.ndarray, t: float) -> float:
        p = start + null_space @ z
        slack = -(ineq_0 + ineq_z @ z)
        if p.min() <= 0 or (len(slack) and slack.min() <= 0):
            return np.inf
        return t * float(p @ np.log(p)) - float(np.log(slack).sum())

    z = np.zeros(null_space.shape[1])
    m = len(ineq_0)
    t = 1.0
    while True:
        for _ in range(100):
            p = start + null_space @ z
            slack = -(ineq_0 + ineq_z @ z)
            grad = t * null_space.T @ (np.log(p) + 1.0) + ineq_z.T @ (1.0 / slack)
            hess = t * (null_space.T * (1.0 / p)) @ null_space + (ineq_z.T * slack**-2) @ ineq_z
            step = -np.linalg.solve(hess, grad)
            decrement = -grad @ step / 2
            if decrement < NEWTON_TOL * max(1.0, t):
                break
            size, current = 1.0, objective(z, t)
            while objective(z + size * step, t) > current + 0.25 * size * grad @ step and size > 1e-12:
                size /= 2
            z = z + size * step
        if m == 0 or m / t < BARRIER_GAP:
            return start + null_space @ z
        t *= 20.0
