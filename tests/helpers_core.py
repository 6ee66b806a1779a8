"""Independent reference implementations used by the core tests (written from the paper, not the package)."""

import numpy as np
from scipy.special import gamma


def psi(a, j):
    """ψ(a, j) = Γ(j − a) / (Γ(−a) Γ(j + 1)), with the a = 0 limit."""
    if a == 0:
        return 1.0 if j == 0 else 0.0
    if float(a).is_integer() and j > a:
        return 0.0
    return gamma(j - a) / (gamma(-a) * gamma(j + 1))


def brute_closed_loop(alpha, A, B, alpha_d, K, x0, u_tilde, J=None):
    """Original network, full memory, under the Theorem-3 law computed step by step (B⁺ by lstsq)."""
    n = len(alpha)
    T = len(u_tilde)
    x = np.zeros((T + 1, n))
    u = np.zeros_like(u_tilde)
    x[0] = x0
    for k in range(T):
        lags = range((k if J is None else min(k, J)) + 1)
        comp = np.array([sum((psi(alpha_d[i], j + 1) - psi(alpha[i], j + 1)) * x[k - j, i] for j in lags)
                         for i in range(n)])
        u[k] = u_tilde[k] - K @ x[k] - np.linalg.lstsq(B, comp, rcond=None)[0]
        mem = np.array([sum(psi(alpha[i], j + 1) * x[k - j, i] for j in range(k + 1)) for i in range(n)])
        x[k + 1] = A @ x[k] + B @ u[k] - mem
    return x, u


def brute_transition(At, T):
    """G_0 = I, G_k = Σ_{j=0}^{k−1} Ã_j G_{k−1−j} (Theorem 4), from explicit Ã_j (list of matrices)."""
    n = At[0].shape[0]
    G = [np.eye(n)]
    for k in range(1, T + 1):
        G.append(sum(At[j] @ G[k - 1 - j] for j in range(k)))
    return G


def target_tilde_A(alpha_d, A_d, T):
    """Ã_0 = A_d − D^{α_d}_1, Ã_j = −D^{α_d}_{j+1} (Theorem 4) with Gamma weights."""
    return [(A_d if j == 0 else 0) - np.diag([psi(a, j + 1) for a in alpha_d]) for j in range(T)]
