"""Tests of clustersync.scenario: shipped files, validation messages, round trips, overrides."""

from __future__ import annotations

import dataclasses
import inspect
import math
import tomllib

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from clustersync import scenario as sc
from clustersync.controllers import ControllerConfig
from clustersync.kinematics import POSITION_INDEX, cluster_forward
from clustersync.robots import BURGER, WAFFLE_PI
from clustersync.scenario import (
    BlockSpec,
    ControllerSpec,
    KickSpec,
    RobotsSpec,
    Scenario,
    ScenarioError,
    SignalSpec,
    TrajectorySpec,
    default_scenario,
    dump_scenario,
    list_scenarios,
    load_scenario,
    parse_override,
    scenario_from_dict,
    scenario_to_dict,
    specs,
    with_overrides,
)
from clustersync.trajectories import paper_trajectory, robot_references

from conftest import SCENARIOS_DIR, SHIPPED

EXPECTED = ["blocked", "crossing6", "far-start", "forest6", "gap3", "hex6", "morph6",
            "moving-obstacle", "noisy-mocap", "pair", "paper", "pentagon5", "ring10", "s1",
            "s1-frame", "s2", "s3", "s4", "s5", "s6", "square4", "swap4", "wedge7"]
#: The obstacle scenarios of issue 13 run as long as their encounter needs.
SAFETY_SHIPPED = ("crossing6", "forest6", "gap3", "moving-obstacle", "swap4")


def shipped_text(name: str) -> str:
    return SCENARIOS_DIR.joinpath(f"{name}.toml").read_text(encoding="utf-8")


# ---------------------------------------------------------------------------------------
# shipped scenarios


def test_the_expected_scenarios_are_shipped():
    assert SHIPPED == EXPECTED
    assert [name for name, _ in list_scenarios()] == EXPECTED


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_scenario_loads_and_is_documented(name):
    s = load_scenario(name)
    text = shipped_text(name)
    data = tomllib.loads(text)
    assert data["name"] == s.name == name
    assert data["description"] and s.description == data["description"]
    assert "\n" not in s.description
    assert text.lstrip().startswith("#"), f"{name}.toml has no leading comment"
    # perturbation scenarios run longer so modes A and B both recover in the run
    if name in SAFETY_SHIPPED:
        assert s.safety.enabled and 10.0 <= s.duration <= 150.0
    else:
        assert s.duration == (240.0 if name in ("s6", "blocked") else 150.0)
    assert load_scenario(SCENARIOS_DIR.joinpath(f"{name}.toml")) == s  # by path too
    s.trajectory_object()
    assert s.initial_poses().shape == (s.robots.count, 3)
    s.controller.config(s.robots.count, s.robot())


@pytest.mark.parametrize("name", SHIPPED)
def test_round_trip_dict_toml_dict(name):
    s = load_scenario(name)
    d = scenario_to_dict(s)
    text = dump_scenario(s)
    assert tomllib.loads(text) == d
    assert scenario_from_dict(d) == s
    assert scenario_from_dict(tomllib.loads(text)) == s
    assert scenario_from_dict(tomllib.loads(dump_scenario(scenario_from_dict(d)))) == s


def test_default_scenario_is_the_shipped_paper_file_and_the_spec_experiment():
    s = default_scenario()
    assert s == load_scenario("paper")
    assert (s.robots.model, s.robots.count, s.trajectory.preset, s.duration) == (
        "burger", 3, "S1", 150.0)
    c = s.controller
    assert (c.mode, c.k, c.mu, c.mu_bar, c.beta_g, c.beta_bar, c.k_q, c.K, c.L) == (
        "A", 1.0, 1.0, -0.3, 1.0, -0.3, 1.5, 0.3, 2.0)
    assert s.disturbances == (KickSpec(robot=2, time=60.0, dx=0.15, dy=0.10),)
    assert s.robot() is BURGER


def test_shipped_scenarios_have_the_described_content():
    s6 = load_scenario("s6")
    assert s6.trajectory.preset == "S6"
    assert s6.disturbances == (KickSpec(robot=2, time=60.0, dx=0.15, dy=0.10),)
    assert load_scenario("blocked").disturbances == (BlockSpec(robot=2, start=60.0, end=70.0),)
    sens = load_scenario("noisy-mocap").sensing
    assert (sens.position_noise, sens.heading_noise, sens.latency, sens.capture_rate_hz,
            sens.dropout) == (0.002, 0.01, 0.02, 120.0, 0.01)
    for i in range(1, 6):
        assert load_scenario(f"s{i}").trajectory.preset == f"S{i}"
        assert load_scenario(f"s{i}").disturbances == ()


def test_far_start_is_clockwise_and_half_a_metre_to_a_metre_off():
    s = load_scenario("far-start")
    P = s.initial_poses()
    assert s.robots.initial_poses is not None
    v2, v3 = P[1, :2] - P[0, :2], P[2, :2] - P[0, :2]
    assert v2[0] * v3[1] - v2[1] * v3[0] < 0  # clockwise order 1 -> 2 -> 3
    assert cluster_forward(P)[8] < 0
    desired = robot_references(s.trajectory_object(), 0.0).positions
    dist = np.linalg.norm(P[:, :2] - desired, axis=1)
    assert np.all((dist >= 0.5) & (dist <= 1.0)), dist
    with pytest.raises(ScenarioError, match=r"^controller\.signed_beta: .*clockwise start"):
        with_overrides(s, {"controller.signed_beta": False})


def test_pair_is_two_robots_on_the_s1_circle():
    s = load_scenario("pair")
    traj = s.trajectory_object()
    assert s.robots.count == 2 and traj.n_robots == 2 and s.trajectory.preset is None
    t = np.linspace(0.0, 150.0, 31)
    expected = TrajectorySpec(preset="S1").build(2).evaluate(t)[0]
    np.testing.assert_allclose(traj.evaluate(t)[0], expected, atol=1e-12)
    np.testing.assert_allclose(expected[:, 3], sc.PAIR_HALF_DISTANCE)
    np.testing.assert_allclose(expected[:, :3], paper_trajectory("S1").evaluate(t)[0][:, :3])


# ---------------------------------------------------------------------------------------
# broken scenarios: each must raise a one-line ScenarioError naming the field

BROKEN = {
    "unknown-top": ("controler = {}\n", "controler"),
    "unknown-nested": ("[controller]\nkk = 1.0\n", "controller.kk"),
    "unknown-signal-key": ("[trajectory.variables.p]\nofset = 0.5\n",
                           "trajectory.variables.p.ofset"),
    "unknown-variable": ("[trajectory.variables.r]\noffset = 0.5\n", "trajectory.variables.r"),
    "wrong-type": ('[controller]\nk = "fast"\n', "controller.k"),
    "bool-not-number": ("[controller]\nk = true\n", "controller.k"),
    "section-not-table": ("robots = 3\n", "robots"),
    "negative-gain": ("[controller]\nk = -1.0\n", "controller.k"),
    "zero-k_q": ("[controller]\nk_q = [1.5, 0.0, 1.5]\n", "controller.k_q.1"),
    "negative-K": ("[controller]\nK = -0.3\n", "controller.K"),
    "K-length": ("[controller]\nK = [0.3, 0.3]\n", "controller.K"),
    "k_q-length": ("[controller]\nk_q = [1.5, 1.5]\n", "controller.k_q"),
    "p-zero": ("[trajectory.variables.p]\noffset = 0.0\n", "trajectory.variables.p"),
    "p-reaches-zero": ("[trajectory.variables.p]\noffset = 0.5\nterms = [[0.6, 60.0, 0.0]]\n",
                       "trajectory.variables.p"),
    "period-negative": ("[trajectory.variables.p]\noffset = 0.5\nterms = [[0.1, -6.0, 0.0]]\n",
                        "trajectory.variables.p.terms.0.1"),
    "nan": ("[controller]\nmu = nan\n", "controller.mu"),
    "inf": ("duration = inf\n", "duration"),
    "nan-in-pose": ("[robots]\ninitial_poses = [[0.0, 0.0, nan], [1.0, 0.0, 0.0], "
                    "[0.0, 1.0, 0.0]]\n", "robots.initial_poses.0.2"),
    "missing-robot": ("[robots]\ninitial_poses = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]\n",
                      "robots.initial_poses"),
    "offset-count": ("[robots]\ncount = 2\ninitial_offset = [[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], "
                     "[0.0, 0.0, 0.1]]\n", "robots.initial_offset"),
    "short-pose": ("[robots]\ninitial_poses = [[0.0, 0.0, 0.0], [1.0, 0.0], [0.0, 1.0, 0.0]]\n",
                   "robots.initial_poses.1"),
    "coincident-start": ("[robots]\ninitial_poses = [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], "
                         "[0.0, 1.0, 0.0]]\n", "robots.initial_poses"),
    "count": ("[robots]\ncount = 51\n", "robots.count"),
    "model": ('[robots]\nmodel = "waffle"\n', "robots.model"),
    "disturbance-robot-4": ('[[disturbances]]\ntype = "kick"\nrobot = 4\ntime = 60.0\n',
                            "disturbances.0.robot"),
    "disturbance-robot-0": ('[[disturbances]]\ntype = "kick"\nrobot = 0\ntime = 60.0\n',
                            "disturbances.0.robot"),
    "disturbance-late": ('[[disturbances]]\ntype = "kick"\nrobot = 2\ntime = 151.0\n',
                         "disturbances.0.time"),
    "block-end-before-start": ('[[disturbances]]\ntype = "block"\nrobot = 2\nstart = 70.0\n'
                               "end = 60.0\n", "disturbances.0.end"),
    "block-missing-end": ('[[disturbances]]\ntype = "block"\nrobot = 2\nstart = 60.0\n',
                          "disturbances.0.end"),
    "disturbance-no-type": ("[[disturbances]]\nrobot = 2\ntime = 60.0\n",
                            "disturbances.0.type"),
    "disturbance-bad-type": ('[[disturbances]]\ntype = "push"\nrobot = 2\ntime = 60.0\n',
                             "disturbances.0.type"),
    "disturbance-unknown-key": ('[[disturbances]]\ntype = "kick"\nrobot = 2\ntime = 6.0\n'
                                "dz = 0.1\n", "disturbances.0.dz"),
    "second-disturbance": ('[[disturbances]]\ntype = "kick"\nrobot = 2\ntime = 6.0\n'
                           '[[disturbances]]\ntype = "slip"\nrobot = 1\nstart = 1.0\n'
                           'end = 2.0\nwheel = "middle"\n', "disturbances.1.wheel"),
    "dropout-1": ("[sensing]\ndropout = 1.0\n", "sensing.dropout"),
    "negative-noise": ("[sensing]\nposition_noise = -0.001\n", "sensing.position_noise"),
    "bad-mode": ('[controller]\nmode = "D"\n', "controller.mode"),
    "bad-saturation": ('[controller]\nsaturation = "clamp"\n', "controller.saturation"),
    "L-out-of-range": ("[controller]\nL = 1.0\n", "controller.L"),
    "bad-preset": ('[trajectory]\npreset = "S7"\n', "trajectory.preset"),
    "preset-none-incomplete": ('[trajectory]\npreset = "none"\n[trajectory.variables.p]\n'
                               "offset = 0.5\n", "trajectory.variables"),
    "variable-of-other-n": ("[robots]\ncount = 2\n[trajectory.variables.p]\noffset = 0.5\n",
                            "trajectory.variables.p"),
    "bad-format": ('[outputs]\nformats = ["png", "gif"]\n', "outputs.formats.1"),
    "seed-float": ("seed = 1.5\n", "seed"),
    "bad-name": ('name = "my run"\n', "name"),
    "unsigned-beta-clockwise-desired": ("[controller]\nsigned_beta = false\n"
                                        "[trajectory.variables.beta_c]\noffset = -1.0\n",
                                        "controller.signed_beta"),
}


@pytest.mark.parametrize("key", sorted(BROKEN))
def test_broken_scenario_is_rejected_naming_the_field(key, tmp_path):
    text, field = BROKEN[key]
    path = tmp_path / f"{key}.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{field}: "), msg
    assert info.value.field == field
    assert msg.endswith(f"(in {path})"), msg


def test_messages_name_value_and_range():
    cases = [({"controller": {"k": -1.0}},
              "controller.k: expected a number in (0, 1000], got -1.0"),
             ({"controller": {"k": "fast"}},
              "controller.k: expected a number in (0, 1000], got 'fast' (str)"),
             ({"sensing": {"dropout": 1.0}},
              "sensing.dropout: expected a number in [0, 1), got 1.0"),
             ({"robots": {"initial_poses": [[0, 0, 0], [1, 0, 0]]}},
              "robots.initial_poses: expected 3 poses (robots.count), got 2"),
             ({"disturbances": [{"type": "kick", "robot": 4, "time": 1.0}]},
              "disturbances.0.robot: expected an integer in [1, 3] (robots.count), got 4"),
             ({"controler": {}}, "controler: unknown key (did you mean 'controller'?); allowed: "
                                 "name, description,")]
    for data, start in cases:
        with pytest.raises(ScenarioError) as info:
            scenario_from_dict(data)
        assert str(info.value).startswith(start), str(info.value)
    with pytest.raises(ScenarioError, match=r"^controller\.k: .* \(in s1\.toml\)$"):
        scenario_from_dict({"controller": {"k": 0}}, source="s1.toml")


def test_toml_syntax_error_names_file_and_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('name = "x"\nduration = \n', encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert "invalid TOML" in msg and "line 2" in msg and str(path) in msg and "\n" not in msg


def test_missing_file_and_unknown_name_list_the_shipped_scenarios(tmp_path):
    for arg in (tmp_path / "nope.toml", "nope.toml", "s7"):
        with pytest.raises(ScenarioError) as info:
            load_scenario(arg)
        assert "far-start" in str(info.value) and "paper" in str(info.value)
    with pytest.raises(ScenarioError, match="did you mean 'paper'"):
        load_scenario("papr")


# ---------------------------------------------------------------------------------------
# direct construction, specs and their methods


def test_direct_construction_validates_and_normalises():
    with pytest.raises(ScenarioError) as info:
        ControllerSpec(k=-1.0)
    assert info.value.field == "k"
    with pytest.raises(ScenarioError, match=r"^controller\.k:"):
        Scenario(controller={"k": -1.0})
    s = Scenario(robots={"count": 2}, controller={"K": [1, 2, 3, 4]})
    assert isinstance(s.robots, RobotsSpec) and s.controller.K == (1.0, 2.0, 3.0, 4.0)
    with pytest.raises(ScenarioError, match=r"^duration:"):
        dataclasses.replace(s, duration=-1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.duration = 3.0  # type: ignore[misc]
    assert hash(default_scenario()) == hash(load_scenario("paper"))
    with pytest.raises(TypeError, match="unexpected keyword"):
        ControllerSpec(gain=1.0)  # type: ignore[call-arg]


def test_controller_spec_gains_and_config():
    spec = ControllerSpec(mode="B", k_q=(1.0, 2.0, 3.0), K=0.5, rate_hz=100.0,
                          saturation="clip", omega_filter_tau=0.0)
    cfg = spec.config(3, WAFFLE_PI)
    assert isinstance(cfg, ControllerConfig)
    assert (cfg.mode, cfg.n, cfg.robot, cfg.saturation, cfg.omega_filter_tau) == (
        "B", 3, WAFFLE_PI, "clip", 0.0)
    assert cfg.dt == pytest.approx(0.01)
    np.testing.assert_array_equal(cfg.gains.heading_gains(3), [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(spec.gains(3).cluster_gains(3), np.full(6, 0.5))
    with pytest.raises(ScenarioError, match=r"^controller\.k_q:"):
        spec.config(2, BURGER)
    assert load_scenario("pair").controller_config().n == 2


def test_trajectory_spec_build():
    s1 = paper_trajectory("S1")
    t = np.linspace(0.0, 100.0, 11)
    base = TrajectorySpec().build(3)
    np.testing.assert_allclose(base.evaluate(t)[0], s1.evaluate(t)[0])
    spec = TrajectorySpec(preset="s4", variables={"q": {"offset": 0.6, "rate": 0.0}})
    assert spec.preset == "S4" and spec.variables["q"] == SignalSpec(offset=0.6)
    c = spec.build(3).evaluate(t)[0]
    np.testing.assert_allclose(c[:, 4], 0.6)  # q replaced
    np.testing.assert_allclose(c[:, 3], paper_trajectory("S4").evaluate(t)[0][:, 3])  # p kept
    sig = SignalSpec(offset=0.1, rate=0.2, terms=((0.3, 10.0, 0.5),)).signal()
    v = sig.evaluate(np.array([2.0]))[0]
    np.testing.assert_allclose(v, 0.1 + 0.4 + 0.3 * math.sin(2 * math.pi * 0.2 + 0.5))
    with pytest.raises(ScenarioError, match=r"^trajectory\.variables\.p: .*> 0"):
        TrajectorySpec(variables={"p": {"offset": 0.0}}).build(3)
    with pytest.raises(ScenarioError, match=r"^trajectory\.variables\.d: not a variable"):
        TrajectorySpec(variables={"d": {"offset": 0.3}}).build(3)


def test_heading_degrees_converted_at_load_and_round_trip():
    data = {"robots": {"heading_degrees": True,
                       "initial_poses": [[0.0, 1.0, 90], [-0.5, 0.0, 180], [0.5, 0.0, -45]]}}
    s = scenario_from_dict(data)
    assert s.robots.heading_degrees is False
    np.testing.assert_allclose(s.initial_poses(),
                               [[0, 1, math.pi / 2], [-0.5, 0, math.pi], [0.5, 0, -math.pi / 4]])
    assert scenario_from_dict(tomllib.loads(dump_scenario(s))) == s
    rad = scenario_from_dict({"robots": {"initial_poses": [[0.0, 1.0, 3.0], [-0.5, 0.0, 12.0],
                                                           [0.5, 0.0, -1.0]]}})
    np.testing.assert_array_equal(rad.initial_poses()[:, 2], [3.0, 12.0, -1.0])
    # degrees forgotten: 90 "rad" is 14 turns, refused with a hint rather than taken literally
    with pytest.raises(ScenarioError, match=r"^robots\.initial_poses\.0\.2: .*heading_degrees"):
        scenario_from_dict({"robots": {"initial_poses": data["robots"]["initial_poses"]}})


# ---------------------------------------------------------------------------------------
# initial poses


@pytest.mark.parametrize("name", ["s1", "s2", "s3", "s4", "s5", "pair"])
def test_default_start_is_desired_formation_plus_offset(name):
    s = load_scenario(name)
    n = s.robots.count
    P = s.initial_poses()
    offset = np.array(sc.DEFAULT_INITIAL_OFFSET[:n])
    desired = P - offset
    ref = robot_references(s.trajectory_object(), 0.0)
    np.testing.assert_allclose(desired[:, :2], ref.positions, atol=1e-12)
    np.testing.assert_allclose(np.cos(desired[:, 2] - ref.heading), 1.0, atol=1e-12)
    c = cluster_forward(desired)
    c_d = s.trajectory_object().evaluate(0.0)[0]
    got = c[list(POSITION_INDEX[n])]
    got[2] = c_d[2] + math.remainder(got[2] - c_d[2], 2 * math.pi)  # θ_c wrapped in c
    np.testing.assert_allclose(got, c_d, atol=1e-12)
    np.testing.assert_allclose(P[:, :2].mean(0), c_d[:2] + offset[:, :2].mean(0), atol=1e-12)
    assert np.all(np.abs(P[:, 2]) <= math.pi)


def test_explicit_offset_and_explicit_poses():
    s = scenario_from_dict({"robots": {"initial_offset": [[0.0, 0.0, 0.0]] * 3}})
    ref = robot_references(s.trajectory_object(), 0.0)
    np.testing.assert_allclose(s.initial_poses()[:, :2], ref.positions)
    np.testing.assert_allclose(s.initial_poses()[:, 2], ref.heading)
    poses = [[0.0, 1.0, 3.0], [-0.5, 0.0, -2.0], [0.5, 0.0, 0.25]]
    s = scenario_from_dict({"robots": {"initial_poses": poses}})
    np.testing.assert_array_equal(s.initial_poses(), poses)


# ---------------------------------------------------------------------------------------
# overrides


def test_with_overrides_applies_and_revalidates():
    base = default_scenario()
    s = with_overrides(base, {"controller.mu_bar": 0, "sensing.position_noise": 0.002,
                              "duration": 60, "trajectory.preset": "S3",
                              "disturbances.0.time": 30, "trajectory.variables.q.offset": 0.7})
    assert s.controller.mu_bar == 0.0 and s.sensing.position_noise == 0.002
    assert s.duration == 60.0 and s.trajectory.preset == "S3"
    assert s.disturbances[0] == KickSpec(robot=2, time=30.0, dx=0.15, dy=0.10)
    assert s.trajectory.variables == {"q": SignalSpec(offset=0.7)}
    assert base == default_scenario()  # the base is untouched
    assert dataclasses.replace(s, controller=base.controller) != s
    back = with_overrides(s, {"trajectory.variables.q": None, "sensing.capture_rate_hz": 90.0})
    assert back.trajectory.variables == {} and back.sensing.capture_rate_hz == 90.0
    assert with_overrides(back, {"sensing.capture_rate_hz": None}).sensing.capture_rate_hz is None
    assert with_overrides(base, {}) == base


@pytest.mark.parametrize(("overrides", "field", "fragment"), [
    ({"controller.kk": 1.0}, "controller.kk", "unknown key"),
    ({"foo.bar": 1.0}, "foo", "override foo.bar"),
    ({"controller.k": -1.0}, "controller.k", "override controller.k = -1.0"),
    ({"duration": 1.0}, "disturbances.0.time", "duration"),
    ({"disturbances.1.time": 3.0}, "disturbances.1.time", "index"),
    ({"disturbances.x.time": 3.0}, "disturbances.x.time", "index"),
    ({"duration.x": 3.0}, "duration.x", "not a table"),
    ({"controller..k": 3.0}, "controller..k", "dotted path"),
    ({"robots.count": 2, "controller.K": [0.3] * 6}, "controller.K", "4 values"),
])
def test_with_overrides_errors_name_the_path(overrides, field, fragment):
    with pytest.raises(ScenarioError) as info:
        with_overrides(default_scenario(), overrides)
    assert info.value.field == field
    assert fragment in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(("text", "expected"), [
    ("controller.mu_bar=0,-0.3", ("controller.mu_bar", [0, -0.3])),  # 0: TOML integer
    ("duration = 60", ("duration", [60])),
    ("trajectory.preset=S3", ("trajectory.preset", ["S3"])),
    ('name="a,b", c', ("name", ["a,b", "c"])),
    ("controller.signed_beta=true,false", ("controller.signed_beta", [True, False])),
    ("controller.K=[0.3, 0.3, 0.3, 0.3, 0.3, 0.3],0.5",
     ("controller.K", [[0.3] * 6, 0.5])),
    ("sensing.latency=1e-3", ("sensing.latency", [0.001])),
    ("disturbances.0.time=30", ("disturbances.0.time", [30])),
])
def test_parse_override(text, expected):
    path, values = parse_override(text)
    assert (path, values) == expected
    assert [type(v) for v in values] == [type(v) for v in expected[1]]


@pytest.mark.parametrize("text", ["controller.k", "=1", "controller.k=", "a b=1",
                                  "controller.k=[1,2", "controller.k=1,", 'name="x'])
def test_parse_override_errors(text):
    with pytest.raises(ScenarioError) as info:
        parse_override(text)
    assert "\n" not in str(info.value)


def test_parse_override_feeds_with_overrides():
    path, values = parse_override("controller.mu_bar=0,-0.3")
    runs = [with_overrides(default_scenario(), {path: v}) for v in values]
    assert [r.controller.mu_bar for r in runs] == [0.0, -0.3]
    path, values = parse_override("sensing.heading_noise=nan")
    with pytest.raises(ScenarioError, match=r"^sensing\.heading_noise: expected a finite"):
        with_overrides(default_scenario(), {path: values[0]})


# ---------------------------------------------------------------------------------------
# property: random valid scenarios survive TOML


finite = st.floats(-10.0, 10.0, allow_nan=False, allow_subnormal=False)
positive = st.floats(1e-3, 10.0)


@st.composite
def scenarios(draw) -> Scenario:
    n = draw(st.sampled_from([2, 3]))
    m = 6 if n == 3 else 4
    controller = {
        "mode": draw(st.sampled_from(["A", "B", "C", "classic"])),
        "k": draw(positive), "mu": draw(finite), "mu_bar": draw(finite),
        "k_q": draw(st.one_of(positive, st.lists(positive, min_size=n, max_size=n))),
        "K": draw(st.one_of(positive, st.lists(positive, min_size=m, max_size=m))),
        "rate_hz": draw(st.floats(1.0, 1000.0)),
        "ref_speed_fraction": draw(st.floats(0.01, 1.0)),
    }
    duration = draw(st.floats(10.0, 1e4))  # ≥ 10 control periods at the slowest rate
    start = draw(st.floats(0.0, duration / 2))
    disturbances = [
        {"type": "kick", "robot": draw(st.integers(1, n)), "time": draw(st.floats(0, duration)),
         "dx": draw(finite), "dtheta": draw(st.floats(-math.pi, math.pi))},
        {"type": "slip", "robot": draw(st.integers(1, n)), "start": start,
         "end": draw(st.floats(start + 1e-3, duration)), "wheel": "right",
         "factor": draw(st.floats(0.0, 2.0))},
    ]
    sensing = {"position_noise": draw(st.floats(0.0, 0.5)),
               "capture_rate_hz": draw(st.one_of(st.none(), st.floats(1.0, 1e4)))}
    sensing = {k: v for k, v in sensing.items() if v is not None}
    variables = {"x_c": {"offset": draw(finite), "terms": [[draw(finite),
                                                             draw(st.floats(0.1, 10.0)),
                                                             draw(st.floats(-6.0, 6.0))]]}}
    return scenario_from_dict({
        "duration": duration, "seed": draw(st.integers(0, 2**62)),
        "robots": {"count": n}, "controller": controller, "sensing": sensing,
        "trajectory": {"preset": draw(st.sampled_from(specs._PRESETS)), "variables": variables},
        "disturbances": disturbances,
        "outputs": {"formats": draw(st.lists(st.sampled_from(["png", "svg", "pdf"]),
                                             unique=True))},
    })


@given(scenarios())
def test_random_scenarios_round_trip_through_toml(s):
    assert scenario_from_dict(tomllib.loads(dump_scenario(s))) == s


# ---------------------------------------------------------------------------------------
# documentation contract for this module


PUBLIC = [getattr(sc, name) for name in sc.__all__]


@pytest.mark.parametrize("obj", [o for o in PUBLIC if inspect.isclass(o)],
                         ids=lambda o: o.__name__)
def test_public_classes_document_their_fields(obj):
    doc = obj.__doc__ or ""
    names = list(getattr(obj, "__dataclass_fields__", {})) or ["detail", "field", "source"]
    missing = [f for f in names if f not in doc]
    assert not missing, f"{obj.__name__}: {missing} not in its docstring"


def _documented(func) -> None:
    doc = inspect.getdoc(func) or ""
    params = [p for p in inspect.signature(func).parameters if p not in ("self", "cls")]
    if params:
        assert "Parameters\n" in doc, f"{func.__qualname__}: no Parameters section"
        for p in params:
            assert p in doc.split("Returns")[0], f"{func.__qualname__}: {p!r} undocumented"
    assert "Returns\n" in doc, f"{func.__qualname__}: no Returns section"


def test_public_functions_and_methods_have_numpydoc_sections():
    for obj in PUBLIC:
        if inspect.isfunction(obj):
            _documented(obj)
        elif inspect.isclass(obj):
            for name, member in vars(obj).items():
                if not name.startswith("_") and inspect.isfunction(member):
                    _documented(member)
