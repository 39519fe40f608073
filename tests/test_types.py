"""User-facing types (issue 10): Diagnostics.map, ControllerState, the config-taking
controller_step, Metrics with real booleans, the package's exports and the one defaults
table."""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from collections.abc import Mapping
from importlib import resources

import numpy as np
import pytest

import clustersync
import clustersync.controllers as C
import clustersync.metrics as M
from clustersync.defaults import DEFAULTS
from clustersync.errors import ShapeError
from clustersync.gains import Gains
from clustersync.kinematics import cluster_inverse
from clustersync.scenario import default_scenario
from clustersync.scenario.specs import ControllerSpec


def _poses(batch=()):
    P = cluster_inverse(np.array([0.8, 0.0, 0.0, 0, 0, 0, 0.5, 0.5, math.pi / 3]))
    P[:, :2] += [[0.1, 0.15], [-0.15, 0.1], [0.2, -0.1]]
    return np.broadcast_to(P, (*batch, 3, 3)).copy()


def _jets():
    cd = np.zeros((3, 6))
    cd[0] = [0.8, 0.0, 0.0, 0.5, 0.5, math.pi / 3]
    cd[1, 1] = 0.08
    return cd


# ---------------------------------------------------------------------------------------
# Diagnostics.map


def test_diagnostics_map_applies_to_every_field_and_keeps_the_type():
    d = C.empty_diagnostics((4, 5), 3).map(np.zeros_like)
    assert type(d) is C.Diagnostics
    m = d.map(lambda a: a[1:3])
    assert type(m) is C.Diagnostics and m._fields == d._fields
    for name in d._fields:
        assert getattr(m, name).shape == (2, *getattr(d, name).shape[1:])
        assert getattr(m, name).dtype == getattr(d, name).dtype
    seen = []
    d.map(lambda a: seen.append(a) or a)
    assert len(seen) == len(d._fields)


# ---------------------------------------------------------------------------------------
# ControllerState


def test_controller_state_round_trips_the_kernel_vector_exactly():
    g = np.random.default_rng(0)
    flat = g.normal(size=(4, 15))
    flat[:, 12:] = g.integers(0, 2, size=(4, 3)).astype(float)
    st = C._state_from_flat(flat, 3)
    assert st.references.shape == (4, 3, 2) and st.heading_valid.dtype == np.bool_
    assert st.shape == (4,) and st.n == 3
    np.testing.assert_array_equal(C._state_to_flat(st), flat)
    np.testing.assert_array_equal(st.references[1], flat[1, :6].reshape(3, 2))
    np.testing.assert_array_equal(st.heading, flat[:, 6:9])
    np.testing.assert_array_equal(st.omega, flat[:, 9:12])


def test_controller_init_names_the_state():
    cfg = C.ControllerConfig()
    P = _poses((2,))
    st = C.controller_init(P, cfg)
    assert isinstance(st, C.ControllerState)
    np.testing.assert_array_equal(st.references, P[..., :2])
    np.testing.assert_array_equal(st.heading, P[..., 2])
    assert not st.heading_valid.any() and not st.omega.any() and st.is_finite()
    one = st[1]
    assert one.shape == () and one.references.shape == (3, 2)
    with pytest.raises(ShapeError, match="heading"):
        C.ControllerState(np.zeros((3, 2)), np.zeros(2), np.zeros(3), np.zeros(3, bool))


def test_controller_step_equals_the_kernel_path_bit_for_bit():
    cfg = C.ControllerConfig(mode="A")
    P = _poses((3,))
    st = C.controller_init(P, cfg)
    flat = C._init_flat(P, 3)
    for _ in range(5):
        r = C.controller_step(P, _jets(), st, cfg)
        cmd, flat, d = C._step_flat(P, _jets(), flat, cfg.params())
        np.testing.assert_array_equal(r.commands, cmd)
        np.testing.assert_array_equal(C._state_to_flat(r.state), flat)
        for a, b in zip(r.diagnostics, d, strict=True):
            np.testing.assert_array_equal(a, b)
        st = r.state
        assert r.state.heading_valid.all()
    assert r.commands.shape == (3, 3, 2)


def test_controller_step_takes_one_config_per_run():
    cfgs = [C.ControllerConfig(mode=m) for m in ("A", "B", "C")]
    P = _poses((3,))
    st = C.controller_init(P, cfgs[0])
    batch = C.controller_step(P, _jets(), st, cfgs)
    for i, c in enumerate(cfgs):
        one = C.controller_step(P[i], _jets(), st[i], c)
        np.testing.assert_array_equal(batch.commands[i], one.commands)
    with pytest.raises(ShapeError, match="ControllerState"):
        C.controller_step(P, _jets(), C._state_to_flat(st), cfgs[0])


# ---------------------------------------------------------------------------------------
# Metrics


def _metrics():
    return M.finalize(M.empty_accumulators(1)[0], 0.02, 1.0)


def test_metrics_is_a_frozen_dataclass_and_a_mapping():
    m = _metrics()
    assert isinstance(m, M.Metrics) and isinstance(m, Mapping)
    assert dataclasses.is_dataclass(m)
    names = M.metric_names()
    assert [f.name for f in dataclasses.fields(m)] == names == list(m) == list(m.keys())
    assert len(m) == len(names) and m["tracking_iae"] == m.tracking_iae
    assert type(m.converged) is bool and type(m.diverged) is bool
    assert all(type(getattr(m, k)) is float for k in names if k not in M.FLAGS)
    assert m["converged"] == 1.0 or m["converged"] == 0.0  # True == 1.0 still holds
    assert dict(m.items()) == m.as_dict() and m == m.as_dict()
    with pytest.raises(KeyError):
        m["no_such_metric"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.tracking_iae = 1.0  # type: ignore[misc]
    r = dataclasses.replace(m, peak_wheel_speed_applied=math.nan)
    assert math.isnan(r["peak_wheel_speed_applied"]) and r.tracking_iae == m.tracking_iae


def test_metrics_write_json_booleans():
    doc = json.loads(json.dumps(_metrics().as_dict()))
    assert doc["converged"] in (True, False) and doc["diverged"] in (True, False)


def test_metrics_document_writes_true_false():
    from clustersync.io import metrics_document
    from clustersync.results import SimulationResult

    s = default_scenario()
    res = SimulationResult((s,), np.array([0]), np.arange(3) * 0.02, None, None, None,
                           (dataclasses.replace(_metrics(), tracking_settling_time=math.nan),))
    text = json.dumps(metrics_document(res))
    assert '"converged": true' in text or '"converged": false' in text
    assert '"tracking_settling_time": null' in text
    assert res.metrics_table()["converged"].dtype == bool


# ---------------------------------------------------------------------------------------
# exports


@pytest.mark.parametrize("name", [
    "FeasibilityReport", "ConditioningReport", "RobotReferences", "write_run", "read_bag",
    "load_sweep", "run_sweep", "SweepSpec", "SweepResult", "ControllerState", "Metrics",
    "DEFAULTS"])
def test_package_exports(name):
    assert name in clustersync.__all__
    assert getattr(clustersync, name) is not None


# ---------------------------------------------------------------------------------------
# one defaults table


def test_the_defaults_table_feeds_every_default():
    spec = ControllerSpec()
    for key, value in DEFAULTS.items():
        assert getattr(spec, key) == value, key
    g, cfg = Gains(), C.ControllerConfig()
    for key in ("k", "mu", "mu_bar", "beta_g", "beta_bar"):
        assert getattr(g, key) == DEFAULTS[key], key
    assert g.k_q == (DEFAULTS["k_q"],) and g.K == (DEFAULTS["K"],)
    for key in ("mode", "ref_speed_fraction", "v_min", "omega_filter_tau", "saturation",
                "reference_leash"):
        assert getattr(cfg, key) == DEFAULTS[key], key
    assert cfg.dt == 1.0 / DEFAULTS["rate_hz"] and cfg.gains == g
    assert spec.config(3, default_scenario().robot()) == cfg


def test_paper_toml_and_default_scenario_agree_with_the_defaults_field_by_field():
    text = resources.files("clustersync").joinpath("scenarios/paper.toml").read_text("utf-8")
    section = tomllib.loads(text)["controller"]
    assert set(section) == set(DEFAULTS)
    ctrl = default_scenario().controller
    for key, value in DEFAULTS.items():
        assert section[key] == value and type(section[key]) is type(value), key
        assert getattr(ctrl, key) == value, key
