"""pipeline.model.power: rotary-wing P(V) (Sec. II-B, Table I) and trajectory energy."""

import numpy as np
import pytest

from pipeline.model.power import (
    flight_power,
    max_endurance_speed,
    max_range_speed,
    trajectory_energy,
)
from pipeline.study.schema import Scenario

SC = Scenario()


def test_hover_power():
    # P(0) = P_0 + P_i = 79.86 + 88.63 = 168.49 W (Table I; docs/design.md section 2).  Exact
    # arithmetic on the table values, so only floating-point rounding is tolerated.
    assert float(flight_power(0.0, SC)) == pytest.approx(168.49, abs=1e-9)


def test_maximum_range_speed():
    # docs/design.md section 2: V_e = argmin P(V)/V = 18.30 m/s at 8.83 J/m (the paper's Sec. V
    # uses V_e = 18.3 m/s).  Quoted to 2 decimals -> tolerance half a unit: 0.005.
    V_e = max_range_speed(SC)
    assert V_e == pytest.approx(18.30, abs=5e-3)
    assert float(flight_power(V_e, SC)) / V_e == pytest.approx(8.83, abs=5e-3)
    # it is a minimum of energy per metre
    for dv in (-0.5, 0.5):
        assert float(flight_power(V_e + dv, SC)) / (V_e + dv) > float(flight_power(V_e, SC)) / V_e


def test_maximum_endurance_speed():
    # docs/design.md section 2: V_me = argmin P(V) = 10.21 m/s (2 decimals -> 0.005) with
    # P = 126.0 W (1 decimal -> 0.05).
    V_me = max_endurance_speed(SC)
    assert V_me == pytest.approx(10.21, abs=5e-3)
    assert float(flight_power(V_me, SC)) == pytest.approx(126.0, abs=5e-2)


def test_power_formula_at_speed():
    # eq. (11) evaluated term by term at V = 20 m/s
    V = 20.0
    ref = (
        SC.P_0 * (1 + 3 * V**2 / SC.U_tip**2)
        + SC.P_i * np.sqrt(np.sqrt(1 + V**4 / (4 * SC.v_0**4)) - V**2 / (2 * SC.v_0**2))
        + 0.5 * SC.d_0 * SC.rho * SC.s * SC.A_p * V**3
    )
    assert float(flight_power(V, SC)) == pytest.approx(ref, rel=1e-12)


def test_trajectory_energy():
    # two 1 m segments at 10 m/s, then a hover segment of 2 s; 0.5 s of transmission
    q = np.array([[0, 0], [1, 0], [2, 0], [2, 0]], float)
    T = np.array([0.1, 0.1, 2.0])
    tau = np.array([[0.1], [0.1], [0.3]])
    E = trajectory_energy(q, T, tau, SC)
    ref = 0.2 * float(flight_power(10.0, SC)) + 2.0 * 168.49 + SC.P_c * 0.5
    assert E == pytest.approx(ref, rel=1e-12)
