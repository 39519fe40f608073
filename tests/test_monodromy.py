"""Tests of the numerical monodromy of the full closed loop through the engine."""

from __future__ import annotations

import json

import numpy as np
import pytest

from clustersync import floquet as F
from clustersync.errors import RangeError
from clustersync.gains import Gains
from clustersync.monodromy import numerical_monodromy

from conftest import sc

DT = 0.02


def test_numerical_monodromy_mode_b_agrees_with_the_exact_one():
    s = sc("s1", controller__mode="B")
    num = numerical_monodromy(s)
    exact = F.floquet_certificate(s.trajectory_object(), s.gains(), 3, DT,
                                  optimize=False)
    assert num.state_names == tuple(f"{v}_{i}" for i in (1, 2, 3) for v in "xyq")
    assert num.horizon == pytest.approx(60.0) and num.control_steps == 3000
    # the position block carries the 2n exact multipliers; the headings decay as (1 − T k_q)^P
    top = num.multipliers[:6]
    for z in exact.multipliers:
        assert np.abs(top - z).min() < 1e-5 * max(1.0, abs(z)) + 1e-7
    assert num.rho == pytest.approx(exact.rho, rel=1e-5)
    assert num.rate == pytest.approx(exact.rate, rel=1e-4)
    assert num.marginal == ()
    text = num.summary()
    assert "mode B" in text and "ρ = " in text
    json.dumps(num.to_dict(), allow_nan=False)


@pytest.mark.parametrize("mode", ["A", "C"])
def test_numerical_monodromy_modes_a_and_c(mode):
    num = numerical_monodromy(sc("s1", controller__mode=mode))
    assert len(num.state_names) == 7 * 3 and num.jacobian.shape == (21, 21)
    assert "ref_x_1" in num.state_names and "omega_filter_3" in num.state_names
    assert 0.0 < num.rho < 1.0 and num.marginal == ()
    assert num.orbit_residual < 1e-3


def test_numerical_monodromy_names_the_undamped_states_on_a_line():
    # S5 travels along +x: in mode B the lateral errors (y) have multiplier 1
    s = sc("s5", controller__mode="B", controller__k_q=3.0)
    num = numerical_monodromy(s, period=20.0, settle=20.0)
    assert num.rho == pytest.approx(1.0, abs=1e-6)
    names = {nm for _, states in num.marginal for nm in states}
    assert len(num.marginal) == 3 and names <= {"y_1", "y_2", "y_3"}
    assert "y_1" in num.summary()


def test_numerical_monodromy_of_a_pair():
    num = numerical_monodromy(sc("pair", controller__mode="B"))
    exact = F.floquet_certificate(sc("pair").trajectory_object(), Gains(), 2, DT,
                                  optimize=False)
    assert num.n == 2 and len(num.state_names) == 6
    assert num.rho == pytest.approx(exact.rho, rel=1e-4)


def test_numerical_monodromy_bad_input():
    with pytest.raises(RangeError, match="period"):
        numerical_monodromy(sc("s5", controller__mode="B"))
    with pytest.raises(RangeError, match="eps"):
        numerical_monodromy(sc("s1"), eps=0.5)
    with pytest.raises(RangeError, match="scenario"):
        numerical_monodromy("s1")


@pytest.mark.slow
def test_numerical_monodromy_with_a_motor_lag_perturbs_the_wheels():
    num = numerical_monodromy(sc("s1", controller__mode="A", actuation__motor_lag=0.1),
                                settle=120.0)
    assert num.state_names[-2:] == ("wheel_R_3", "wheel_L_3") and len(num.state_names) == 27
    plain = numerical_monodromy(sc("s1", controller__mode="A"), settle=120.0)
    assert num.rho == pytest.approx(plain.rho, rel=0.01)  # a 0.1 s lag barely matters


# ---------------------------------------------------------------- six robots

HEX_RING = dict(robots__count=6, formation__shape="polygon", formation__radius=0.6,
                controller__coupling__kind="graph", controller__coupling__topology="ring",
                controller__coupling__weight=0.3)


def _exact_hexagon():
    s = sc("s1", controller__mode="B", **HEX_RING)
    return F.floquet_certificate(s.trajectory_object(), s.controller.gains(6), 6, DT,
                                 optimize=False)


def test_numerical_monodromy_of_a_hexagon_mode_b_is_the_exact_one():
    num = numerical_monodromy(sc("s1", controller__mode="B", **HEX_RING))
    exact = _exact_hexagon()
    assert num.n == 6 and len(num.state_names) == 18 and num.state_names[-1] == "q_6"
    for z in exact.multipliers:
        assert np.abs(num.multipliers[:12] - z).min() < 1e-5 * max(1.0, abs(z)) + 1e-7
    assert num.rho == pytest.approx(exact.rho, rel=1e-5)


@pytest.mark.parametrize("mode", ["A", "C"])
def test_numerical_monodromy_of_a_hexagon_modes_a_and_c(mode):
    num = numerical_monodromy(sc("s1", controller__mode=mode, **HEX_RING))
    assert len(num.state_names) == 7 * 6 and num.jacobian.shape == (42, 42)
    assert {"ref_x_6", "ref_heading_6", "omega_filter_6"} <= set(num.state_names)
    assert 0.0 < num.rho < 1.0 and num.marginal == () and num.orbit_residual < 1e-3
    # measured: on the converged orbit the slowest mode is mode B's synchronization mode
    # (mode C to round-off, the cascade of mode A within 0.1 % at n = 6, 1 % at n = 3)
    assert num.rho == pytest.approx(_exact_hexagon().rho, rel=1e-6 if mode == "C" else 0.01)
