"""The paper's Restriction (Definition 2) of a finite MDP to one operating region."""

from __future__ import annotations

import numpy as np

from btbench.tabular.mdp import FiniteMDP


def restrict(mdp: FiniteMDP, region: np.ndarray, v_plus: np.ndarray) -> FiniteMDP:
    """Restrict `mdp` to the states in `region`, eqs. (5)-(6).

    Transitions from the region keep p and r; a transition to s' outside the region earns
    r(s, s', a) + v_plus[s'] and ends there, since every state outside the region is made
    absorbing with zero reward (the added states S_add; the rest are unreachable). The state
    indexing stays that of `mdp`, so values of the restriction and of P0 line up.
    """
    outside = ~region
    p = mdp.P.copy()
    p[:, outside, :] = 0.0
    idx = np.flatnonzero(outside)
    p[:, idx, idx] = 1.0
    r = mdp.R.copy()
    r[:, outside, :] = 0.0
    crossing = np.ix_(np.arange(mdp.n_actions), np.flatnonzero(region), idx)
    r[crossing] += v_plus[idx]
    return FiniteMDP(P=p, R=r, gamma=mdp.gamma, terminal=outside | mdp.terminal)
