"""pipeline.model.rate: closed-form R-hat (eq. single IRS rate, MIMU form), its gradient
(Appendix B) and Lemma 1."""

from functools import partial

import numpy as np
import pytest

from pipeline.model.channel import distances, link_gains
from pipeline.model.rate import expected_rate, rate_general, rate_matching, rate_no_irs
from pipeline.study.schema import Scenario

SC = Scenario()
G = link_gains(SC)
RNG = np.random.default_rng(7)

# Central differences with h = 1e-5 d: truncation h^2 R'''/6 ~ 1e-10 d^2 R/d^3 and rounding
# eps R / h are both < 1e-7 of |dR/dd| ~ alpha R/d for d in [20, 400] m; rtol 1e-6 leaves
# an order of magnitude of margin.
FD_REL_STEP = 1e-5
FD_RTOL = 1e-6


def _fd(f, d):
    """Central finite-difference gradient of a scalar-per-row f over the last axis of d."""
    out = np.empty_like(d)
    for i in range(d.shape[-1]):
        h = FD_REL_STEP * d[..., i]
        dp, dm = d.copy(), d.copy()
        dp[..., i] += h
        dm[..., i] -= h
        out[..., i] = (f(dp) - f(dm)) / (2 * h)
    return out


def _links(L):
    """Link constants of the direct link plus L-1 IRSs serving UE 0 (the paper's values)."""
    p = np.concatenate([[G.p_U[0]], G.p_I[: L - 1]])
    eps = np.concatenate([[G.eps_U], G.eps_I[: L - 1, 0]])
    zeta = np.concatenate([[G.zeta_U], G.zeta_I[: L - 1, 0]])
    alpha = np.concatenate([[G.alpha_U], np.full(L - 1, G.alpha_I)])
    return p, eps, zeta, alpha


@pytest.mark.parametrize("L", [1, 2, 3, 5])
def test_expected_rate_gradient_matches_finite_differences(L):
    p, eps, zeta, alpha = _links(L)
    d = RNG.uniform(20.0, 400.0, size=(16, L))
    R, g = expected_rate(d, p, eps, zeta, alpha, G.B, grad=True)
    fd = _fd(lambda x: expected_rate(x, p, eps, zeta, alpha, G.B), d)
    np.testing.assert_allclose(g, fd, rtol=FD_RTOL)
    assert np.all(g < 0)  # the rate falls with every distance
    np.testing.assert_array_equal(R, expected_rate(d, p, eps, zeta, alpha, G.B))


def test_wrapper_gradients_match_finite_differences():
    N = 6
    d_U = RNG.uniform(30.0, 300.0, size=(N, SC.K))
    d_I = RNG.uniform(30.0, 300.0, size=(N, SC.W))

    def general_of_d_U(k):
        """R_k of rate_general against UE k's direct distances x [N x 1]."""
        return lambda x: rate_general(
            G, np.column_stack([x if j == k else d_U[:, j : j + 1] for j in range(SC.K)]), d_I
        )[:, k]

    def general_of_d_I(k):
        """R_k of rate_general against the IRS-UAV distances x [N x W]."""
        return lambda x: rate_general(G, d_U, x)[:, k]

    def no_irs_of_d_U(k):
        """R_k of rate_no_irs against UE k's direct distances x [N x 1]."""
        return lambda x: rate_no_irs(G, np.where(np.arange(SC.K) == k, x, d_U))[:, k]

    _, gU, gI = rate_general(G, d_U, d_I, grad=True)
    for k in range(SC.K):
        fdU = _fd(general_of_d_U(k), d_U[:, k : k + 1].copy())
        np.testing.assert_allclose(gU[:, k : k + 1], fdU, rtol=FD_RTOL)
        fdI = _fd(general_of_d_I(k), d_I.copy())
        np.testing.assert_allclose(gI[:, k, :], fdI, rtol=FD_RTOL)
    _, mU, mI = rate_matching(G, d_U, d_I, grad=True)
    for w in range(SC.W):
        for k in range(SC.K):

            def f(x, w=w, k=k):
                dU = d_U.copy()
                dI = d_I.copy()
                dU[:, k], dI[:, w] = x[:, 0], x[:, 1]
                return rate_matching(G, dU, dI)[:, w, k]

            fd = _fd(f, np.column_stack([d_U[:, k], d_I[:, w]]))
            np.testing.assert_allclose(
                np.column_stack([mU[:, w, k], mI[:, w, k]]), fd, rtol=FD_RTOL
            )
    _, nU = rate_no_irs(G, d_U, grad=True)
    for k in range(SC.K):
        fd = _fd(no_irs_of_d_U(k), d_U[:, k : k + 1].copy())
        np.testing.assert_allclose(nU[:, k : k + 1], fd, rtol=FD_RTOL)


@pytest.mark.parametrize("L", [1, 2, 3, 5])
def test_lemma1_convexity_in_the_distances(L):
    # Lemma 1: R is convex in u for any non-negative eps, zeta, alpha.  Midpoint (Jensen)
    # test on random pairs, with the paper's constants and with random ones; the slack is
    # floating-point rounding of R (~1e-16 relative), taken as 1e-12 relative.
    for trial in range(2):
        p, eps, zeta, alpha = _links(L)
        if trial:
            p = RNG.uniform(0.05, 1.0, L)
            eps = 10 ** RNG.uniform(5, 12, L)
            zeta = np.sqrt(eps) * RNG.uniform(0.0, 1.5, L)
            alpha = RNG.uniform(1.0, 4.0, L)
        u1 = RNG.uniform(10.0, 500.0, size=(500, L))
        u2 = RNG.uniform(10.0, 500.0, size=(500, L))
        f = partial(expected_rate, p=p, eps=eps, zeta=zeta, alpha=alpha, B=G.B)
        mid, avg = f((u1 + u2) / 2), (f(u1) + f(u2)) / 2
        assert np.all(mid <= avg * (1 + 1e-12))
        # and the gradient gives a global under-estimator (what SCA relies on)
        R1, g1 = expected_rate(u1, p, eps, zeta, alpha, G.B, grad=True)
        assert np.all(f(u2) >= (R1 + np.sum(g1 * (u2 - u1), axis=1)) * (1 - 1e-12))


def test_no_irs_rate_is_the_direct_link_formula():
    # Sec. V benchmark: R = B p_U log2(1 + gamma_U^2 d^-alpha_U).  The state sum computes
    # log1p(x)/ln 2 instead of log2(1 + x): equal up to a few ulps, hence rtol 1e-14.
    d_U = RNG.uniform(100.0, 400.0, size=(20, SC.K))
    ref = G.B * G.p_U * np.log2(1.0 + G.eps_U * d_U**-G.alpha_U)
    np.testing.assert_allclose(rate_no_irs(G, d_U), ref, rtol=1e-14)
    # and p_I = 0 in the general case removes every IRS state: the same rate
    d_I = RNG.uniform(100.0, 400.0, size=(20, SC.W))
    np.testing.assert_allclose(rate_general(G.without_irs(), d_U, d_I), ref, rtol=1e-14)


def test_matching_with_one_irs_equals_general():
    sc = Scenario(q_I=((15.0, 75.0),))
    g = link_gains(sc)
    q = RNG.uniform(0, 100, size=(10, 2))
    d_U = distances(q, sc.q_U, sc.H_A, sc.H_U)
    d_I = distances(q, sc.q_I, sc.H_A, sc.H_I)
    np.testing.assert_allclose(
        rate_matching(g, d_U, d_I)[:, 0, :], rate_general(g, d_U, d_I), rtol=1e-15
    )
    # an IRS can only help: the rate with it exceeds the no-IRS rate
    assert np.all(rate_general(g, d_U, d_I) > rate_no_irs(g, d_U))
