"""The MuJoCo plant (issue 6): open loop against the unicycle, closed-loop convergence, the
kick, the shared sensing model, result directories, reproducibility, bad model parameters
and the rendered video.

Closed-loop thresholds are the kinematic tests' own (tests/test_sim.py): over the final 1 s
of the shipped 150 s runs, every robot's ‖e_i‖, every position cluster error and every
heading error below 1e-2, and the metrics' ``converged`` flag (every group below its
settling threshold). No extra time is needed under physics: the runs settle within 1 s of
their kinematic twins (tracking settling S1 32.5 s vs 31.9 s), so the physics runs get the
same 150 s, plus: the integrated tracking error within 10 % of the kinematic run.

Every physics simulation runs once per module (fixtures).
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from clustersync import metrics as M
from clustersync.errors import RangeError
from clustersync.io import write_run
from clustersync.physics import (
    PhysicsWorld,
    build_mjcf,
    check_model,
    open_loop,
    simulate_physics,
)
from clustersync.render import render_video
from clustersync.robots import BURGER, WAFFLE_PI, RobotParams, unicycle_step
from clustersync.scenario import (
    PhysicsSpec,
    ScenarioError,
    scenario_from_dict,
    with_overrides,
)
from clustersync.sim import simulate

from conftest import results_equal, sc, step_index

POS = [0, 1, 2, 6, 7, 8]  # position part of a 9-vector e_c


def phys(name: str, **overrides):
    return sc(name, plant="mujoco", **overrides)


# ---------------------------------------------------------------------------------------
# open loop


OPEN = [(BURGER, 0.10, 0.30), (BURGER, 0.15, -0.40), (BURGER, 0.0, 1.0), (BURGER, 0.20, 0.0),
        (WAFFLE_PI, 0.10, 0.30), (WAFFLE_PI, 0.18, -0.40), (WAFFLE_PI, 0.0, -1.2)]
OPEN_FAST = {(BURGER.name, 0.10, 0.30), (WAFFLE_PI.name, 0.0, -1.2)}  # the edit-test loop's two


@pytest.mark.parametrize(("robot", "v", "w"), [
    pytest.param(r, v, w, id=f"{r.name}-v{v}-w{w}",
                 marks=() if (r.name, v, w) in OPEN_FAST else pytest.mark.slow)  # ~0.25 s each
    for r, v, w in OPEN])
def test_open_loop_matches_the_unicycle_integral(robot, v, w):
    T = 10.0
    r = open_loop(robot, v, w, T)
    p0 = r.poses[0]
    expected = unicycle_step(p0[None], [[v, w]], T)[0]
    heading = r.poses[-1, 2] - p0[2]  # unwrapped
    tol = max(0.02 * abs(w * T), 0.005)  # 2 %; 5 mrad when the command is straight
    assert abs(heading - w * T) < tol, f"heading {heading:.4f} vs {w * T:.4f} rad"
    err = math.hypot(*(r.poses[-1, :2] - expected[:2]))
    assert err < 0.05, f"final position {err:.4f} m from the unicycle integral"
    # inside the limits the wheels turn at the commanded speeds
    wr, wl = (v + 0.5 * robot.wheel_separation * w) / robot.wheel_radius, \
        (v - 0.5 * robot.wheel_separation * w) / robot.wheel_radius
    np.testing.assert_allclose(r.wheels[-1], [wr, wl], atol=0.02 * robot.wheel_speed_max)
    assert r.peak_tilt < 0.05  # the robot stays on its wheels and caster


@pytest.mark.parametrize("robot", [BURGER, WAFFLE_PI], ids=lambda r: r.name)
def test_wheel_speed_limits_hold(robot):
    wmax = robot.wheel_speed_max
    fast = open_loop(robot, 2.0 * robot.v_max, 0.5, 3.0)
    assert fast.peak_wheel_speed <= wmax * (1 + 1e-3), (fast.peak_wheel_speed, wmax)
    assert np.abs(fast.wheels[-1]).max() == pytest.approx(wmax, rel=0.01)  # at the limit
    free = open_loop(robot, 2.0 * robot.v_max, 0.5, 3.0, limits=False)
    assert free.peak_wheel_speed > 1.5 * wmax  # without the limit the wheels go faster


def test_world_geometry_follows_the_robot_parameters():
    w = PhysicsWorld(WAFFLE_PI, [(0.0, 0.0, 0.3), (1.0, 0.0, 0.0)])
    m = w.model
    assert m.nu == 4 and m.opt.timestep == pytest.approx(0.001)
    assert m.opt.cone == 1 and m.opt.impratio == pytest.approx(10.0)  # elliptic
    total = sum(m.body_mass[m.body_rootid == m.body(f"robot{i}").id].sum() for i in (1, 2))
    assert total == pytest.approx(2 * WAFFLE_PI.mass)
    g = m.geom("wheel_right1")
    assert g.type == 2 and g.size[0] == pytest.approx(WAFFLE_PI.wheel_radius)  # sphere
    a = m.actuator("right1")
    assert a.ctrlrange[1] == pytest.approx(WAFFLE_PI.wheel_speed_max)
    assert a.forcerange[1] == pytest.approx(0.5)
    assert a.gainprm[0] == pytest.approx(3.0)
    np.testing.assert_allclose(w.poses(), [[0.0, 0.0, 0.3], [1.0, 0.0, 0.0]], atol=1e-12)
    y = [m.body(f"wheel_{s}1").pos[1] for s in ("right", "left")]
    assert y[1] - y[0] == pytest.approx(WAFFLE_PI.wheel_separation)


# ---------------------------------------------------------------------------------------
# closed loop


@pytest.fixture(scope="module")
def converge_runs():
    names = ["s1", "s2", "s3", "s4"]
    ph = simulate([phys(n) for n in names])
    kin = simulate([sc(n) for n in names], record=False)
    return {n: (ph.run(i), kin.metrics[i]) for i, n in enumerate(names)}


@pytest.mark.slow  # ~20 s: four 150 s MuJoCo runs
@pytest.mark.parametrize("name", ["s1", "s2", "s3", "s4"])
def test_s1_to_s4_converge_under_physics(converge_runs, name):
    r, kin = converge_runs[name]
    assert r.scenarios[0].plant == "mujoco"
    assert r.t[-1] == pytest.approx(150.0)
    last = r.t >= r.t[-1] - 1.0 - 1e-9
    d = r.diagnostics
    e = np.linalg.norm(d.e[0][last], axis=-1)
    ec = np.abs(d.e_c[0][last][:, POS])
    assert e.max() < 1e-2, f"{name}: max ‖e_i‖ over the final 1 s = {e.max():.3g} m"
    assert ec.max() < 1e-2, f"{name}: max |e_c| over the final 1 s = {ec.max(0)}"
    assert np.all(np.abs(d.e_q[0][last]) < 1e-2)
    m = r.metrics[0]
    assert m["converged"] == 1.0 and m["diverged"] == 0.0
    rel = abs(m["tracking_iae"] - kin["tracking_iae"]) / kin["tracking_iae"]
    assert rel < 0.10, f"{name}: tracking IAE {m['tracking_iae']:.3f} vs kinematic " \
                       f"{kin['tracking_iae']:.3f}"


@pytest.mark.slow  # ~10 s: a 150 s MuJoCo run
def test_the_kick_scenario_recovers_under_physics():
    r = simulate(phys("s6"))
    kin = simulate(sc("s6"), record=False).metrics[0]
    m = r.metrics[0]
    k = step_index(60.0, r.dt)
    tr = np.sqrt((r.diagnostics.e[0] ** 2).sum(axis=(-1, -2)))
    assert tr[k - 1] < 0.02 and tr[k] > 0.15  # settled, then kicked by 0.18 m
    assert m["converged"] == 1.0 and m["diverged"] == 0.0
    assert m["tracking_settling_time"] < kin["tracking_settling_time"] + 10.0
    assert m["tracking_settling_time"] < 180.0  # recovered within 120 s of the kick


@pytest.mark.slow  # ~5 s: an 80 s MuJoCo run
def test_a_blocked_robot_is_held_still():
    s = phys("blocked", duration=80.0)
    b = s.disturbances[0]
    r = simulate(s)
    i = b.robot - 1
    k0, k1 = step_index(b.start, r.dt) + 1, step_index(b.end, r.dt)
    held = r.poses[0, k0:k1, i]
    assert np.ptp(held, axis=0).max() < 1e-6  # held still, by hand
    assert np.ptp(r.poses[0, k0:k1, (i + 1) % 3, :2], axis=0).max() > 0.1  # the others move


def test_slip_with_factor_one_changes_nothing():
    """The per-physics-step loop (taken while a disturbance is active) equals the fast path."""
    base = phys("s1", duration=4.0)
    slip = with_overrides(base, {"disturbances": [
        {"type": "slip", "robot": 1, "start": 1.0, "end": 3.0, "wheel": "left",
         "factor": 1.0}]})
    assert results_equal(simulate(base), simulate(slip))
    half = with_overrides(slip, {"disturbances.0.factor": 0.5})
    assert not np.array_equal(simulate(half).poses, simulate(base).poses)


def test_additive_velocity_and_motor_lag_act_on_the_bodies():
    base = phys("s1", duration=3.0)
    drift = simulate(with_overrides(base, {"disturbances": [
        {"type": "velocity", "robot": 1, "start": 1.0, "end": 3.0, "vx": 0.05, "vy": 0.0,
         "omega": 0.0}]}))
    ref = simulate(base)
    k = step_index(1.0, ref.dt)
    np.testing.assert_array_equal(drift.poses[0, :k + 1], ref.poses[0, :k + 1])
    dx = drift.poses[0, -1, 0, 0] - ref.poses[0, -1, 0, 0]
    assert 0.02 < dx < 0.1  # pushed along +x, the controller pulling back
    lagged = simulate(with_overrides(base, {"actuation.motor_lag": 0.2}))
    moved = np.linalg.norm(np.diff(lagged.poses[0, [0, 10], :, :2], axis=0), axis=-1)
    moved_ref = np.linalg.norm(np.diff(ref.poses[0, [0, 10], :, :2], axis=0), axis=-1)
    assert np.all(moved < 0.8 * moved_ref)  # the first 0.2 s: wheels still spinning up


# ---------------------------------------------------------------------------------------
# the shared sensing model


def test_physics_poses_go_through_the_sensing_model():
    s = phys("s1", duration=6.0, sensing__latency=0.04)
    r = simulate(s)
    P, Mz = r.poses[0], r.measured[0]
    # 40 ms latency at a 50 Hz capture: each measurement is the true pose two steps back
    np.testing.assert_allclose(Mz[2:], P[:-2], atol=1e-12)
    noisy = simulate(phys("s1", duration=6.0, sensing__position_noise=0.002,
                          sensing__heading_noise=0.01))
    dxy = (noisy.measured[0] - noisy.poses[0])[:, :, :2]
    assert np.std(dxy) == pytest.approx(0.002, rel=0.1)
    dq = np.angle(np.exp(1j * (noisy.measured[0] - noisy.poses[0])[:, :, 2]))
    assert np.std(dq) == pytest.approx(0.01, rel=0.1)


def test_capture_between_control_instants_samples_the_physics_steps():
    """A 110 Hz capture with 25 ms latency samples between control instants and between
    physics steps; the sample is the physics trajectory at that time (linear between the
    1-ms physics steps), not the last control instant's or physics step's pose."""
    s = phys("s1", duration=3.0, sensing__capture_rate_hz=110.0, sensing__latency=0.025)
    r = simulate(s)
    for k in (100, 140):
        j = math.floor((k * r.dt - 0.025) * 110.0 + 1e-9)  # the newest sample available
        tau = j / 110.0  # 1.9727 s and 2.7727 s: 0.64 of the way between control instants
        k0 = math.floor(tau / r.dt)
        f = tau / r.dt - k0
        a, b = r.poses[0, k0], r.poses[0, k0 + 1]
        assert np.abs(b - a).max() > 2e-3  # the robots move 2-5 mm per control step
        interp = a + f * (b - a)  # curvature over 20 ms: a few µm
        err = np.abs(r.measured[0, k] - interp).max()
        assert err < 2e-5, f"step {k}: sample {err:.2g} from the trajectory at {tau:.4f} s"


# ---------------------------------------------------------------------------------------
# results on both plants, reproducibility


@pytest.mark.slow  # ~6 s
def test_both_plants_write_comparable_result_directories(tmp_path):
    kin_s = sc("s1", duration=20.0)
    ph_s = dataclasses.replace(kin_s, plant="mujoco")
    kin, ph = simulate(kin_s), simulate(ph_s)
    a = write_run(kin, tmp_path / "kinematic", figures=True, formats=("png",))
    b = write_run(ph, tmp_path / "mujoco", figures=True, formats=("png",))
    assert sorted(p.name for p in a.values()) == sorted(p.name for p in b.values())
    ta = pd.read_parquet(a["timeseries"])
    tb = pd.read_parquet(b["timeseries"])
    assert list(ta.columns) == list(tb.columns) and len(ta) == len(tb)
    ja, jb = (json.loads(p.read_text()) for p in (a["metrics"], b["metrics"]))
    # the MuJoCo run's metrics.json adds MuJoCo's contact counts (issue 13)
    assert ja.keys() | {"contacts"} == jb.keys() and jb["contacts"]["contacts_robot_robot"] == 0
    assert ja["metrics"].keys() == jb["metrics"].keys()
    saved = scenario_from_dict(__import__("tomllib").loads(b["scenario"].read_text()))
    assert saved == ph.scenarios[0] and saved.plant == "mujoco"
    # comparable, not equal: the same controller on a plant with contact and inertia
    assert not np.array_equal(ta[["x_1", "y_1"]].to_numpy(), tb[["x_1", "y_1"]].to_numpy())
    assert np.abs(ta[["x_1", "y_1"]].to_numpy() - tb[["x_1", "y_1"]].to_numpy()).max() < 0.02
    assert jb["metrics"]["tracking_iae"] == pytest.approx(ja["metrics"]["tracking_iae"],
                                                          rel=0.1)


@pytest.mark.slow  # ~1 s: out of the edit-test loop
def test_physics_runs_are_seeded_and_reproducible():
    s = phys("noisy-mocap", duration=8.0)
    one, two = simulate(s), simulate(s)
    assert results_equal(one, two)
    other = simulate(s, seeds=[s.seed + 1])
    assert not np.array_equal(one.measured, other.measured)
    assert not np.array_equal(one.poses, other.poses)  # the noise reaches the plant


def test_a_mixed_batch_runs_each_scenario_on_its_own_plant():
    k, p = sc("s1", duration=3.0), phys("s1", duration=3.0)
    mixed = simulate([p, k, p])
    assert results_equal(mixed.run(1), simulate(k))
    assert results_equal(mixed.run(0), simulate_physics(p))
    assert results_equal(mixed.run(2), mixed.run(0))
    assert [s.plant for s in mixed.scenarios] == ["mujoco", "kinematic", "mujoco"]
    metrics_only = simulate([p, k], record=False)
    assert metrics_only.poses is None
    assert np.array_equal(list(metrics_only.metrics[0].values()),
                          list(mixed.metrics[0].values()), equal_nan=True)


# ---------------------------------------------------------------------------------------
# bad model parameters


def test_bad_robot_parameters_are_named():
    with pytest.raises(RangeError, match=r"burger\.wheel_radius"):
        dataclasses.replace(BURGER, wheel_radius=0.0)
    with pytest.raises(RangeError, match=r"burger\.mass"):
        dataclasses.replace(BURGER, mass=-1.0)
    # objects that skipped RobotParams' own checks are caught before MuJoCo sees them
    fake = SimpleNamespace(**{f.name: getattr(BURGER, f.name)
                              for f in dataclasses.fields(RobotParams)})
    for field, value in (("wheel_radius", 0.0), ("mass", -1.0), ("wheel_separation", math.nan)):
        bad = SimpleNamespace(**{**vars(fake), field: value})
        with pytest.raises(RangeError, match=rf"burger\.{field}: expected a finite value"):
            build_mjcf(bad, [(0, 0, 0)])
    with pytest.raises(RangeError, match=r"burger\.size"):
        build_mjcf(dataclasses.replace(BURGER, size=(0.138, 0.0, 0.192)), [(0, 0, 0)])
    with pytest.raises(RangeError, match=r"burger\.wheel_radius: expected less than the height"):
        check_model(dataclasses.replace(BURGER, wheel_radius=0.3), PhysicsSpec())
    with pytest.raises(RangeError, match=r"burger\.wheel_separation"):
        check_model(dataclasses.replace(BURGER, wheel_separation=0.5), PhysicsSpec())
    with pytest.raises(RangeError, match=r"poses"):
        build_mjcf(BURGER, [(0, math.inf, 0)])


def test_bad_physics_settings_are_named():
    with pytest.raises(RangeError, match=r"physics\.wheel_mass.*burger"):
        simulate(phys("s1", duration=1.0, physics__wheel_mass=0.6))
    with pytest.raises(RangeError, match=r"physics\.timestep: expected a divisor"):
        simulate(phys("s1", duration=1.0, physics__timestep=0.0007))
    with pytest.raises(RangeError, match=r"physics\.contact_timeconst"):
        simulate(phys("s1", duration=1.0, physics__contact_timeconst=0.001))
    for key, value in (("timestep", 0.002), ("torque_limit", -0.5), ("wheel_mass", 0.0),
                       ("actuator_kv", 0.0), ("wheel_armature", -1.0)):
        with pytest.raises(ScenarioError, match=rf"physics\.{key}"):
            phys("s1", **{f"physics__{key}": value})


# ---------------------------------------------------------------------------------------
# video


def decode(path) -> tuple[dict, list[np.ndarray]]:
    import imageio_ffmpeg

    gen = imageio_ffmpeg.read_frames(str(path))
    meta = next(gen)
    w, h = meta["size"]
    frames = [np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in gen]
    return meta, frames


@pytest.mark.slow  # ~1-2 s: out of the edit-test loop
def test_render_video_writes_a_playable_top_view(tmp_path):
    r = simulate(phys("s1", duration=6.0))
    path = render_video(r, tmp_path / "top", fps=10, speedup=2.0, size=320)
    assert path.suffix == ".mp4" and path.read_bytes()[4:8] == b"ftyp"
    meta, frames = decode(path)
    assert meta["size"] == (320, 320)
    assert len(frames) == len(range(0, len(r.t), 10))  # 6 s at 2x speed-up and 10 fps
    assert all(f.std() > 5 for f in frames)  # not blank
    assert not np.array_equal(frames[0], frames[-1])  # the robots moved


@pytest.mark.slow  # ~1-2 s: out of the edit-test loop
def test_run_video_of_a_physics_run_is_a_mujoco_render(tmp_path, capsys, monkeypatch):
    from clustersync import render as physics_render
    from clustersync.cli import main

    calls = []
    real = physics_render.render_video

    def spy(*args, **kwargs):
        calls.append(args)
        return real(*args, **kwargs)

    monkeypatch.setattr(physics_render, "render_video", spy)
    rc = main(["run", "s1", "--set", "plant=mujoco", "--set", "duration=4",
               "--no-figures", "--video", "--out", str(tmp_path / "out")])
    assert rc == 0, capsys.readouterr().err
    assert len(calls) == 1
    video = tmp_path / "out" / "animation.mp4"
    import imageio_ffmpeg

    probe = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-v", "error", "-i", str(video),
                            "-f", "null", "-"], capture_output=True, text=True, timeout=60,
                           check=False)
    assert probe.returncode == 0 and probe.stderr.strip() == "", probe.stderr
    assert len(decode(video)[1]) == len(range(0, 201, 25))  # 4 s at 10x and 20 fps
    assert "wrote 4 files" in capsys.readouterr().out


def test_metrics_of_a_physics_run_have_every_name():
    r = simulate(phys("s1", duration=2.0), record=False)
    assert list(r.metrics[0]) == M.metric_names()
