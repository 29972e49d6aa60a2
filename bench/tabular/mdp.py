"""Finite MDPs, value iteration and exact policy evaluation (paper Section III-B).

An MDP holds P[a, s, s'] = p(s' | s, a) and R[a, s, s'] = r(s, s', a) (Definition 1), a discount
gamma and a mask of terminal (absorbing, zero-reward) states. gamma = 1 is allowed: the grid
tasks count time to completion, so values are minus the number of steps. Policies that never
reach a terminal state then have value -inf, which `evaluate_policy` reports exactly instead of
diverging.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from btbench.errors import SpecError

TIE_TOLERANCE = 1e-9


@dataclass(frozen=True)
class FiniteMDP:
    P: np.ndarray  # (A, S, S) transition probabilities
    R: np.ndarray  # (A, S, S) reward r(s, s', a)
    gamma: float
    terminal: np.ndarray  # (S,) bool: absorbing states with zero reward

    def __post_init__(self) -> None:
        a, s, s2 = self.P.shape
        if s != s2 or self.R.shape != self.P.shape:
            raise SpecError(f"P and R must both be (A, S, S), got {self.P.shape}, {self.R.shape}")
        if not np.allclose(self.P.sum(axis=2), 1.0):
            raise SpecError("every row P[a, s, :] must sum to 1")
        if not 0.0 < self.gamma <= 1.0:
            raise SpecError(f"gamma must be in (0, 1], got {self.gamma}")
        if self.terminal.shape != (s,):
            raise SpecError(f"terminal mask must be ({s},), got {self.terminal.shape}")
        if self.gamma == 1.0:
            inner = (self.P > 0) & ~self.terminal[None, :, None] & ~self.terminal[None, None, :]
            if (self.R[inner] >= 0).any():
                raise SpecError("with gamma = 1 every step between non-terminal states must cost")

    @property
    def n_states(self) -> int:
        return self.P.shape[1]

    @property
    def n_actions(self) -> int:
        return self.P.shape[0]

    def expected_reward(self) -> np.ndarray:
        """(A, S): sum over s' of p(s'|s,a) r(s,s',a), zero at terminal states."""
        # Multiply only where p > 0: a boundary reward may be -inf (an improper next region).
        r = np.multiply(self.P, self.R, out=np.zeros_like(self.P), where=self.P > 0).sum(axis=2)
        r[:, self.terminal] = 0.0
        return r


def value_iteration(
    mdp: FiniteMDP,
    allowed: np.ndarray | None = None,
    tol: float = 1e-12,
    max_iter: int = 100_000,
) -> tuple[np.ndarray, np.ndarray]:
    """Optimal V (S,) and Q (A, S) of eq. (4), optionally over a restricted action set.

    `allowed` (S, A) bool constrains the actions per state; a given controller is a state with one
    allowed action (Lemma 2). Starting from V = 0 and with a proper policy available this
    converges for gamma = 1 as well (stochastic shortest path).
    """
    r = mdp.expected_reward()
    mask = None if allowed is None else ~allowed.T
    v = np.zeros(mdp.n_states)
    for _ in range(max_iter):
        q = r + mdp.gamma * expectation(mdp.P, v)
        if mask is not None:
            q = np.where(mask, -np.inf, q)
        q[:, mdp.terminal] = 0.0
        v_new = q.max(axis=0)
        same = (v_new == v) | (np.abs(v_new - v) <= tol)  # also where both are -inf
        if same.all():
            return v_new, q
        v = v_new
    raise RuntimeError(f"value iteration did not converge in {max_iter} sweeps")


def expectation(p: np.ndarray, v: np.ndarray) -> np.ndarray:
    """p @ v where v may hold -inf, without the nan of 0 * -inf."""
    finite = np.isfinite(v)
    out = p @ np.where(finite, v, 0.0)
    if not finite.all():
        out[(p[..., ~finite] > 0).any(axis=-1)] = -np.inf
    return out


def greedy(q: np.ndarray) -> np.ndarray:
    """Deterministic greedy policy (S,): the first action within TIE_TOLERANCE of the best."""
    best = q.max(axis=0)
    return np.argmax(q >= best - TIE_TOLERANCE, axis=0)


def trajectory(
    mdp: FiniteMDP,
    policy: np.ndarray,
    state: int,
    stop: np.ndarray | None = None,
    max_steps: int = 10_000,
) -> list[int]:
    """States visited from `state` until a terminal (or `stop`) state, taking the most likely
    successor at each step (the exact path where moves are deterministic)."""
    stop = mdp.terminal if stop is None else stop | mdp.terminal
    path = [state]
    while not stop[path[-1]] and len(path) <= max_steps:
        path.append(int(mdp.P[policy[path[-1]], path[-1]].argmax()))
    return path


def policy_matrix(mdp: FiniteMDP, policy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Transition matrix P_pi (S, S) and expected reward r_pi (S,) of a deterministic policy."""
    states = np.arange(mdp.n_states)
    p_pi = mdp.P[policy, states, :]
    r_pi = mdp.expected_reward()[policy, states]
    return p_pi, r_pi


def proper_states(mdp: FiniteMDP, p_pi: np.ndarray) -> np.ndarray:
    """States from which the chain P_pi reaches a terminal state with probability one."""
    edges = p_pi > 0
    reaches_terminal = _backward_closure(edges, mdp.terminal)
    trapped = ~reaches_terminal
    return ~_backward_closure(edges, trapped)


def _backward_closure(edges: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """States with a path (possibly empty) to any target state."""
    reached = targets.copy()
    while True:
        grown = reached | edges[:, reached].any(axis=1)
        if (grown == reached).all():
            return reached
        reached = grown


def evaluate_policy(mdp: FiniteMDP, policy: np.ndarray) -> np.ndarray:
    """Exact v^pi (S,) by a linear solve of the Bellman equation (eq. (2)).

    With gamma = 1 every step between non-terminal states costs (checked in FiniteMDP), so a
    state that does not reach a terminal state with probability one has value -inf; so does one
    that can reach a -inf reward (a boundary into an improper region).
    """
    p_pi, r_pi = policy_matrix(mdp, policy)
    v = np.zeros(mdp.n_states)
    # -inf where a -inf reward can be reached, or (gamma = 1) termination is not certain.
    doomed = _backward_closure(p_pi > 0, ~np.isfinite(r_pi))
    if mdp.gamma == 1.0:
        doomed |= ~proper_states(mdp, p_pi)
    v[doomed] = -np.inf
    live = ~mdp.terminal & ~doomed
    idx = np.flatnonzero(live)
    if idx.size:
        a = np.eye(idx.size) - mdp.gamma * p_pi[np.ix_(idx, idx)]
        v[idx] = np.linalg.solve(a, r_pi[idx])
    return v


@dataclass(frozen=True)
class Outcome:
    """Per-state outcome of running a policy on an MDP until it terminates."""

    value: np.ndarray  # expected return (S,)
    success: np.ndarray  # probability of ending in a success terminal (S,)
    length: np.ndarray  # expected number of steps to termination (S,), inf if improper


def outcome(mdp: FiniteMDP, policy: np.ndarray, success: np.ndarray) -> Outcome:
    """Exact return, success probability and episode length of a deterministic policy."""
    p_pi, r_pi = policy_matrix(mdp, policy)
    value = evaluate_policy(mdp, policy)
    proper = proper_states(mdp, p_pi)
    # Absorption probability into success terminals: x = P_pi x on live states, x = 1 on success.
    reach = _backward_closure(p_pi > 0, mdp.terminal) & ~mdp.terminal
    prob = success.astype(float)
    idx = np.flatnonzero(reach)
    if idx.size:
        a = np.eye(idx.size) - p_pi[np.ix_(idx, idx)]
        b = p_pi[np.ix_(idx, np.flatnonzero(success))].sum(axis=1)
        prob[idx] = np.linalg.solve(a, b)
    steps = np.where(mdp.terminal, 0.0, np.inf)
    live = np.flatnonzero(proper & ~mdp.terminal)
    if live.size:
        a = np.eye(live.size) - p_pi[np.ix_(live, live)]
        steps[live] = np.linalg.solve(a, np.ones(live.size))
    return Outcome(value=value, success=prob, length=steps)
