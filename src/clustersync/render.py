"""Videos of a run: the matplotlib top-view animation (:func:`animate`) and the MuJoCo top-view
render of a physics run (:func:`render_video`).

Layer: outputs. It may import every layer below (drivers, results, the core); MuJoCo is
imported through :mod:`clustersync.physics`, which sets up headless rendering first.
"""

from __future__ import annotations

import itertools
import math
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from .angles import yaw_to_quaternion
from .errors import ClusterSyncError
from .obstacleplot import (
    _obstacle_box,
    _safe_circles,
    _wall_band,
    draw_obstacles,
    obstacle_centres,
    points_ahead,
)
from .physics.world import PhysicsWorld, mujoco  # mujoco set up for headless rendering
from .plotting import _check, formation_positions
from .robotstyle import closed_outline, outline_order, robot_color, robot_rgb, summarised

if TYPE_CHECKING:  # pragma: no cover
    from .results import SimulationResult


def _top_camera(xy: np.ndarray, aspect: float = 1.0, pad: float = 0.35):
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    lo, hi = xy.min(axis=0) - pad, xy.max(axis=0) + pad
    centre = 0.5 * (lo + hi)
    half = 0.5 * max(hi[0] - lo[0], (hi[1] - lo[1]) * aspect)
    cam.lookat[:] = (centre[0], centre[1], 0.0)
    cam.distance = half / math.tan(math.radians(45.0 / 2)) * 1.02
    cam.azimuth = 90.0
    cam.elevation = -90.0
    return cam


def _add_line(scene, a, b, rgba, width=2.0) -> None:
    if scene.ngeom >= scene.maxgeom:
        return
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3),
                        np.zeros(9), np.asarray(rgba, dtype=np.float32))
    mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, width, np.asarray(a, float),
                         np.asarray(b, float))
    scene.ngeom += 1


def _paint_robots(model, n: int) -> None:
    """Give each robot's chassis and desired-position disc its figure colour (visual only)."""
    for i in range(n):
        r, g, b = robot_rgb(i)
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"chassis{i + 1}")
        if gid >= 0:
            model.geom_rgba[gid] = (r, g, b, 1.0)
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"desired{i + 1}")
        if bid >= 0:
            for k in range(model.body_geomadr[bid], model.body_geomadr[bid]
                           + model.body_geomnum[bid]):
                model.geom_rgba[k] = (r, g, b, model.geom_rgba[k][3])


def render_frames(result, run: int = 0, *, fps: int = 20, speedup: float = 10.0,
                  size: int = 480, tail: float = 10.0):
    """Top-view frames of a run rendered by MuJoCo (a generator of (size, size, 3) uint8).

    The robots (any number) are posed from the recorded true poses at each frame's control
    instant, each chassis in its figure colour (:mod:`clustersync.robotstyle`); translucent
    discs mark the desired formation (exact IK of c_d in the scenario's cluster
    definition), the formation polygon joins the actual (dark) and desired (grey) robots
    in the desired formation's order around its centroid, and a trail in each robot's
    colour shows its last ``tail`` seconds. A scenario's obstacles are in the MuJoCo world
    (moving ones where they are at each frame's time; walls also as a dark line), and the
    view holds them.

    Parameters
    ----------
    result : SimulationResult
        Recorded result.
    run : int
    fps : int
        Frames per second of the video.
    speedup : float
        Simulated seconds per video second.
    size : int
        Frame width and height (pixels).
    tail : float
        Length of each robot's trail (s); 0 draws none.

    Yields
    ------
    ndarray of uint8, (size, size, 3)
    """
    from PIL import Image, ImageDraw

    from .results import check_run
    from .scenario.safety import WallObstacle

    check_run(result, run, needs="videos")
    s = result.scenarios[run]
    robot = s.robot()
    P = result.poses[run]
    desired = formation_positions(result, run)
    order = outline_order(desired)
    world = PhysicsWorld(robot, P[0], s.physics, markers=True,
                         obstacles=s.obstacle_table() if s.obstacles else None)
    m, d = world.model, world.data
    _paint_robots(m, world.n)
    view = np.concatenate([P[..., :2].reshape(-1, 2), desired.reshape(-1, 2)])
    walls = []
    if s.obstacles:  # the camera holds the obstacles; walls (planes seen edge-on) get a line
        lo, hi = _obstacle_box(s, result.t, view, pad=0.0)
        view = np.array([lo, hi])
        walls = [band[:2] for ob in s.obstacles if isinstance(ob, WallObstacle)
                 and (band := _wall_band(ob.point, ob.normal, lo - 1.0, hi + 1.0, 0.0))
                 is not None]
    cam = _top_camera(view)
    trail_step = max(1, round(0.25 / result.dt))  # one trail segment per 0.25 s
    tail_steps = int(tail / result.dt)
    z = robot.wheel_radius
    n = world.n
    # every line of a frame fits: outlines, trails, on top of the model's own geoms
    max_geom = m.ngeom + 2 * (n + 1) + n * (tail_steps // trail_step + 2) + len(walls) + 16
    with mujoco.Renderer(m, size, size, max_geom=max(10000, max_geom)) as renderer:
        for k in _frame_steps(result, fps, speedup):
            world._place_obstacles(float(result.t[k]))  # moving obstacles at the frame's time
            for i in range(n):
                a = world.qadr[i]
                x, y, q = P[k, i]
                d.qpos[a:a + 3] = (x, y, z)
                d.qpos[a + 3:a + 7] = yaw_to_quaternion(q)  # MuJoCo order (w, x, y, z)
                d.mocap_pos[world.mocap[i]] = (desired[k, i, 0], desired[k, i, 1], 0.001)
            mujoco.mj_forward(m, d)
            renderer.update_scene(d, camera=cam)
            a = closed_outline(P[k, :, :2], order[k])
            b = closed_outline(desired[k], order[k])
            for v in range(n if n > 2 else 1):
                _add_line(renderer.scene, (*a[v], 0.21), (*a[v + 1], 0.21),
                          (0.2, 0.2, 0.2, 1.0))
                _add_line(renderer.scene, (*b[v], 0.2), (*b[v + 1], 0.2),
                          (0.5, 0.5, 0.5, 1.0))
            for w0, w1 in walls:
                _add_line(renderer.scene, (*w0, 0.3), (*w1, 0.3), (0.15, 0.15, 0.15, 1.0),
                          width=4.0)
            ks = np.arange(k, max(-1, k - tail_steps - 1), -trail_step)[::-1]
            for i in range(n):
                rgba = (*robot_rgb(i), 1.0)
                for k0, k1 in itertools.pairwise(ks):
                    _add_line(renderer.scene, (*P[k0, i, :2], 0.005), (*P[k1, i, :2], 0.005),
                              rgba, width=1.5)
            img = Image.fromarray(renderer.render())
            ImageDraw.Draw(img).text((8, 6), f"{s.name} (MuJoCo)  t = {result.t[k]:6.1f} s",
                                     fill=(0, 0, 0))
            yield np.asarray(img)


def _write_video(first: np.ndarray, frames, stem: Path, fps: int, **ffmpeg) -> Path:
    """Write ``first`` then ``frames`` (H, W, 3 uint8) as MP4 (ffmpeg), else as GIF."""
    try:
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError, OSError):
        imageio_ffmpeg = None
    if imageio_ffmpeg is not None:
        path = stem.with_suffix(".mp4")
        height, width = first.shape[:2]
        writer = imageio_ffmpeg.write_frames(str(path), (width, height), fps=fps,
                                             codec="libx264", pix_fmt_out="yuv420p",
                                             macro_block_size=1, **ffmpeg)
        writer.send(None)
        try:
            writer.send(np.ascontiguousarray(first))
            for f in frames:
                writer.send(np.ascontiguousarray(f))
        finally:
            writer.close()
        return path
    from PIL import Image

    path = stem.with_suffix(".gif")
    imgs = [Image.fromarray(first)] + [Image.fromarray(f) for f in frames]
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=round(1000 / fps),
                 loop=0)
    return path


def _show_progress(progress: bool | None) -> bool:
    """Progress bars default to on when stderr is a terminal (not in logs or pipes)."""
    return sys.stderr.isatty() if progress is None else bool(progress)


def _counted(frames, bar):
    """Yield ``frames``, ticking ``bar`` after each one and closing it at the end."""
    try:
        for f in frames:
            yield f
            bar.update(1)
    finally:
        bar.close()


def _frame_steps(result, fps: int, speedup: float) -> range:
    """The recorded steps shown as video frames: one every speedup / fps simulated seconds."""
    return range(0, len(result.t), max(1, round(speedup / fps / result.dt)))


def render_video(result, path_stem: str | Path, run: int = 0, *, fps: int = 20,
                 speedup: float = 10.0, size: int = 480, progress: bool | None = None) -> Path:
    """Write a headless MuJoCo top-view video of a run (MP4, GIF without ffmpeg).

    Parameters
    ----------
    result : SimulationResult
        Recorded result (any plant, any robot count; the robots are drawn as the MuJoCo
        model).
    path_stem : str or Path
        Output path without suffix.
    run : int
    fps, speedup, size
        See :func:`render_frames`.
    progress : bool, optional
        Progress bar over the frames (on stderr; ~0.1 s a frame); default when stderr is
        a terminal.

    Returns
    -------
    Path
        The ``.mp4`` (or ``.gif``) written.

    Raises
    ------
    ClusterSyncError
        MuJoCo cannot open an OpenGL context (no EGL/OSMesa); the message says what to set.
    """
    from tqdm.auto import tqdm

    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    n_frames = len(_frame_steps(result, fps, speedup))
    bar = tqdm(total=n_frames, desc="video", unit="frame", disable=not _show_progress(progress),
               file=sys.stderr)
    frames = _counted(render_frames(result, run, fps=fps, speedup=speedup, size=size), bar)
    try:
        first = next(frames)
    except Exception as exc:  # GL context failures come in many types
        if isinstance(exc, ClusterSyncError):
            raise
        raise ClusterSyncError(
            f"video: MuJoCo could not render headless (MUJOCO_GL="
            f"{os.environ.get('MUJOCO_GL', '')!r}): {exc}; set MUJOCO_GL=egl before mujoco "
            "is first imported (import clustersync.physics first), and install EGL (Debian: "
            "libegl1 libgl1-mesa-dri) or use MUJOCO_GL=osmesa with libosmesa6") from None
    return _write_video(first, frames, stem, fps, quality=7)


class TopView:
    """The matplotlib top view of one run, drawn frame by frame (what :func:`animate` writes).

    Robots are triangles pointing along their heading, in their figure colours
    (:mod:`clustersync.robotstyle`), with a trail of their last ``tail`` seconds; the
    formation polygons join the robots in the desired formation's order around its centroid
    (actual: dark, desired: grey dashed); above six robots each robot's number moves with
    it. A scenario's obstacles are drawn as on the paths figure
    (:func:`~clustersync.obstacleplot.draw_obstacles`): static circles and walls (a hatched
    band on the obstacle side) in the background, a moving circle with its faint track and
    its disc where it is at each frame's time; the view then holds them. With
    ``safe_circles`` each robot carries its faint safe-distance circle around its point
    ahead. The static part (axes, grid, labels, static obstacles) is rendered once;
    :meth:`frame` restores it and redraws only the moving artists (blitting), ~10× faster
    than a full redraw.

    Parameters
    ----------
    result : SimulationResult
        Recorded result.
    run : int
        Run index.
    tail : float
        Length of each robot's trail (s).
    safe_circles : bool, optional
        Draw the robots' safe-distance circles; default when the scenario has obstacles and
        the safety filter is on.

    Attributes
    ----------
    fig : Figure
        5 × 5 in at 100 dpi (500 × 500 pixels).
    bodies : list of Polygon
        One triangle per robot (robot order).
    trails : list of Line2D
        One trail per robot.
    numbers : list of Text
        The robot numbers (empty up to six robots).
    actual_line, desired_line : Line2D
        The formation polygons, closed (n + 1 vertices).
    obstacles : list of Artist
        The static obstacle artists (discs, tracks, wall bands and lines).
    moving_obstacles : list of Circle
        The discs of the moving obstacles (empty without).
    safe : list of Circle
        The robots' safe-distance circles (empty without).
    """

    size = 0.06  #: m; a body is 3·size long

    def __init__(self, result: SimulationResult, run: int = 0, tail: float = 20.0, *,
                 safe_circles: bool | None = None) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        _check(result, run)
        scen = self.scenario = result.scenarios[run]
        self.t = result.t
        self.P = result.poses[run]
        self.desired = formation_positions(result, run)
        self.order = outline_order(self.desired)
        self.tail_steps = int(tail / result.dt)
        n = result.n_robots
        self.fig = fig = Figure(figsize=(5.0, 5.0), layout="constrained")
        self.canvas = FigureCanvasAgg(fig)
        self.ax = ax = fig.subplots()
        pad = 0.3
        both = np.concatenate([self.P[..., :2].reshape(-1, 2), self.desired.reshape(-1, 2)])
        if scen.obstacles:
            lo, hi = _obstacle_box(scen, self.t, both, pad=pad)
        else:
            lo, hi = both.min(axis=0) - pad, both.max(axis=0) + pad
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        moving = dict(animated=True)  # left out of the background, drawn per frame
        self.obstacles, self.moving_obstacles, self._tracks = [], [], []
        if scen.obstacles:
            drawn = draw_obstacles(ax, scen, self.t, lo, hi, at=float(self.t[0]),
                                   animated=True)
            self.obstacles = drawn["static"]
            self.moving_obstacles = [disc for disc, _ in drawn["moving"]]
            self._tracks = [obstacle_centres(scen, k, self.t) for _, k in drawn["moving"]]
        if safe_circles is None:
            safe_circles = bool(scen.obstacles) and scen.safety.enabled
        self.safe = _safe_circles(ax, scen, self.P[0]) if safe_circles else []
        for c in self.safe:
            c.set_animated(True)
        self.actual_line, = ax.plot([], [], "-", color="0.2", lw=1.0, **moving)
        self.desired_line, = ax.plot([], [], "--", color="0.5", lw=1.0, **moving)
        self.trails = [ax.plot([], [], "-", color=robot_color(i), lw=1.0, **moving)[0]
                       for i in range(n)]
        self.bodies = [ax.fill([0, 0, 0], [0, 0, 0], color=robot_color(i), **moving)[0]
                       for i in range(n)]
        self.numbers = [ax.text(0, 0, str(i + 1), color=robot_color(i), fontsize=7,
                                fontweight="bold", ha="center", va="center", **moving)
                        for i in range(n)] if summarised(n) else []
        # the name (static) and the time (per frame) above the axes, clear of every robot
        ax.set_title(result.scenarios[run].name, loc="left", fontsize=9)
        self.label = ax.annotate("", xy=(1.0, 1.0), xycoords="axes fraction", xytext=(0, 6),
                                 textcoords="offset points", ha="right", va="baseline",
                                 fontsize=9, **moving)
        self._artists = [*self.moving_obstacles, *self.safe, *self.trails, self.actual_line,
                         self.desired_line, *self.bodies, *self.numbers, self.label]
        self.canvas.draw()  # lays out once and renders the static background
        fig.set_layout_engine("none")  # the layout cannot change: limits and labels are fixed
        self._background = self.canvas.copy_from_bbox(fig.bbox)

    def frame(self, k: int) -> np.ndarray:
        """The image at recorded step ``k``.

        Parameters
        ----------
        k : int
            Index into the recorded time steps.

        Returns
        -------
        ndarray of uint8, shape (500, 500, 3)
            RGB, a copy (the canvas buffer is reused by the next frame).
        """
        P, s = self.P[k], self.size
        ang = P[:, 2, None] + np.array([0.0, 2.5, -2.5])  # nose, rear corners
        rad = s * np.array([2.0, 1.0, 1.0])
        tri = P[:, None, :2] + rad[:, None] * np.stack([np.cos(ang), np.sin(ang)], -1)
        k0 = max(0, k - self.tail_steps)
        for i, body in enumerate(self.bodies):
            body.set_xy(tri[i])
            self.trails[i].set_data(self.P[k0:k + 1, i, 0], self.P[k0:k + 1, i, 1])
        if self.numbers:  # beside each body, away from the formation's centroid
            rel = P[:, :2] - P[:, :2].mean(axis=0)
            u = rel / np.maximum(np.hypot(rel[:, 0], rel[:, 1]), 1e-9)[:, None]
            for i, txt in enumerate(self.numbers):
                txt.set_position(P[i, :2] + 3.5 * s * u[i])
        a = closed_outline(P[:, :2], self.order[k])
        d = closed_outline(self.desired[k], self.order[k])
        self.actual_line.set_data(a[:, 0], a[:, 1])
        self.desired_line.set_data(d[:, 0], d[:, 1])
        for disc, track in zip(self.moving_obstacles, self._tracks, strict=True):
            disc.set_center(tuple(track[k]))
        if self.safe:
            for c, z in zip(self.safe, points_ahead(self.scenario, P), strict=True):
                c.set_center(tuple(z))
        self.label.set_text(f"t = {self.t[k]:6.1f} s")
        self.canvas.restore_region(self._background)
        for art in self._artists:
            self.ax.draw_artist(art)
        return np.ascontiguousarray(np.asarray(self.canvas.buffer_rgba())[..., :3])


def animate(result: SimulationResult, path_stem: str | Path, run: int = 0, fps: int = 20,
            speedup: float = 10.0, tail: float = 20.0, *,
            progress: bool | None = None, safe_circles: bool | None = None) -> Path:
    """Top-view animation of a run (:class:`TopView`) for any number of robots, with the
    scenario's obstacles.

    Written as MP4 when an ffmpeg is available (``imageio-ffmpeg`` ships one), else GIF.

    Parameters
    ----------
    result : SimulationResult
        Recorded result.
    path_stem : str or Path
        Output path without suffix.
    run : int
        Run index.
    fps : int
        Frames per second of the video.
    speedup : float
        Simulated seconds per video second.
    tail : float
        Length of the path trail drawn behind each robot (s).
    progress : bool, optional
        Progress bar over the frames (on stderr); default when stderr is a terminal.
    safe_circles : bool, optional
        The robots' safe-distance circles (:class:`TopView`); default when the scenario has
        obstacles and the safety filter is on.

    Returns
    -------
    Path
        The written file (``.mp4`` or ``.gif``).
    """
    from tqdm.auto import tqdm

    view = TopView(result, run, tail, safe_circles=safe_circles)
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    steps = _frame_steps(result, fps, speedup)
    bar = tqdm(total=len(steps), desc="video", unit="frame",
               disable=not _show_progress(progress), file=sys.stderr)
    frames = _counted((view.frame(k) for k in steps), bar)
    return _write_video(next(frames), frames, stem, fps, bitrate="1800k", quality=None)
