"""Settling-time bounds checked by integrating the scalar comparison system.

The comparison system is integrated directly in V (not in the substituted
variable w = V^(1/mu) the bounds are derived with), so these tests are an
independent check of the closed forms in stlqp.fixedtime.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from stlqp.control.fixedtime import (
    exponents,
    gains_for_deadline,
    largest_admissible_slack,
    settling_time_parsegov,
    settling_time_polyakov,
    settling_time_with_slack,
)


def time_to_zero(a1, a2, g1, g2, delta, v0, t_max=1e3):
    """First time V' = -a1 V^g1 - a2 V^g2 + delta V reaches (numerically) zero.

    Integrated in y = log V, y' = -a1 V^(g1-1) - a2 V^(g2-1) + delta, which
    keeps the huge rates near a large V0 well scaled; stops at the V whose
    (1 - g2)-th power is 1e-9. The time left from there to 0 is then at most
    1e-9 / (a2 (1 - g2) - delta 1e-9), negligible.
    """
    log_floor = math.log(1e-9) / (1.0 - g2)

    def rhs(t, y):
        # V^(g-1) = exp((g-1) y), clipped: trial steps of the integrator may overshoot
        up = math.exp(min((g1 - 1.0) * y[0], 700.0))
        down = math.exp(min((g2 - 1.0) * y[0], 700.0))
        return [-a1 * up - a2 * down + delta]

    def hit(t, y):
        return y[0] - log_floor

    hit.terminal = True
    hit.direction = -1
    sol = solve_ivp(rhs, (0.0, t_max), [math.log(v0)], method="DOP853", rtol=1e-11, atol=1e-12, events=hit)
    assert sol.status == 1, "never reached zero"
    return float(sol.t_events[0][0])


def test_exponents():
    assert exponents(5) == pytest.approx((1.2, 0.8))
    with pytest.raises(ValueError):
        exponents(1.0)
    with pytest.raises(ValueError):
        exponents(float("nan"))


def test_paper_rule_matches_paper_constraints():
    # paper QP u P1: 2/T <= a1 (g1 - 1), 2/T <= a2 (1 - g2), at equality
    g = gains_for_deadline(10.0, 5.0, "paper")
    assert g.a1 * (g.gamma1 - 1) == pytest.approx(2 / 10.0)
    assert g.a2 * (1 - g.gamma2) == pytest.approx(2 / 10.0)
    assert settling_time_polyakov(g.a1, g.a2, g.gamma1, g.gamma2) == pytest.approx(10.0)
    # the tight bound is smaller: the paper's gains over-deliver by 4/pi
    assert g.settling_bound == pytest.approx(10.0 * math.pi / 4)


def test_tight_rule_bound_is_deadline():
    g = gains_for_deadline(3.0, 5.0, "tight")
    assert g.settling_bound == pytest.approx(3.0)
    assert g.a1 == pytest.approx(5 * math.pi / 6)


@pytest.mark.parametrize("mu", [2.0, 5.0, 10.0])
@pytest.mark.parametrize("deadline", [0.5, 2.0, 10.0])
def test_tight_gains_reach_zero_at_deadline_from_large_start(mu, deadline):
    g = gains_for_deadline(deadline, mu, "tight")
    w0 = 1e3  # V0 = w0^mu: settling time within 0.1 % of the supremum
    t = time_to_zero(g.a1, g.a2, g.gamma1, g.gamma2, 0.0, w0**mu)
    assert t <= deadline * (1 + 1e-6)
    assert t >= deadline * 0.99


@settings(max_examples=60, deadline=None)
@given(
    mu=st.floats(1.5, 12.0),
    a1=st.floats(0.1, 10.0),
    a2=st.floats(0.1, 10.0),
    log_v0=st.floats(-6.0, 12.0),
)
def test_bounds_hold_from_many_starts(mu, a1, a2, log_v0):
    g1, g2 = exponents(mu)
    v0 = 10.0**log_v0
    t = time_to_zero(a1, a2, g1, g2, 0.0, v0)
    assert t <= settling_time_parsegov(a1, a2, mu) * (1 + 1e-6)
    assert t <= settling_time_polyakov(a1, a2, g1, g2) * (1 + 1e-6)
    # closed form from a finite start is exact, not just a bound
    assert t == pytest.approx(settling_time_with_slack(a1, a2, mu, 0.0, v0), rel=1e-4, abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(
    mu=st.floats(1.5, 12.0),
    a1=st.floats(0.1, 10.0),
    a2=st.floats(0.1, 10.0),
    fraction=st.floats(0.0, 0.95),
    log_v0=st.floats(-4.0, 10.0),
)
def test_slack_bound_holds(mu, a1, a2, fraction, log_v0):
    g1, g2 = exponents(mu)
    delta = fraction * largest_admissible_slack(a1, a2)
    v0 = 10.0**log_v0
    t = time_to_zero(a1, a2, g1, g2, delta, v0)
    bound = settling_time_with_slack(a1, a2, mu, delta)
    assert t <= bound * (1 + 1e-6)
    assert t == pytest.approx(settling_time_with_slack(a1, a2, mu, delta, v0), rel=1e-4, abs=1e-6)


def test_slack_bound_limits():
    a1 = a2 = 2.0
    assert settling_time_with_slack(a1, a2, 5.0, 0.0) == pytest.approx(settling_time_parsegov(a1, a2, 5.0))
    assert settling_time_with_slack(a1, a2, 5.0, 4.0) == math.inf
    # more slack, longer bound
    values = [settling_time_with_slack(a1, a2, 5.0, d) for d in np.linspace(0, 3.9, 10)]
    assert np.all(np.diff(values) > 0)


def test_bad_arguments():
    with pytest.raises(ValueError):
        gains_for_deadline(0.0, 5.0)
    with pytest.raises(ValueError):
        gains_for_deadline(1.0, 5.0, "fast")
    with pytest.raises(ValueError):
        settling_time_with_slack(1.0, 1.0, 5.0, -1.0)
