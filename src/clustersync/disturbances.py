"""The disturbance table and its stage kernels: kicks, held robots, slip and drift.

A run's disturbances are rows of a table (:func:`clustersync.batch.compile_batch` builds
it), ``(type, robot (0-based), t0, t1, a, b, c)``:

* a **kick** (:data:`DIST_KICK`) displaces robot ``robot`` by (a m, b m, c rad) at the
  first control step at or after t0 (:func:`kick_due`, :func:`apply_kicks`, stage 1 of
  the loop, :mod:`clustersync.engine`);
* a **block** (:data:`DIST_BLOCK`) holds it still, a **slip** (:data:`DIST_SLIP`) scales
  one wheel's ground speed (a: 0 right, 1 left; b the factor), and a **velocity**
  (:data:`DIST_VELOCITY`) adds the world-frame velocity (a, b m/s, c rad/s), each over
  [t0, t1), inside the plant (:func:`disturbance_effects`).

Every plant (kinematic, MuJoCo, the virtual robots) calls these kernels, so a disturbance
means one thing in every driver. Times are compared with the tolerance :data:`EPS_T`, the
engine's for sample instants.

Layer: kernels on the engine's tables (imports the angle helpers and the compile policy).
"""

from __future__ import annotations

from ._jit import kernel
from .angles import wrap

# disturbance table columns: type, robot (0-based), t0, t1, a, b, c
DIST_NONE, DIST_KICK, DIST_BLOCK, DIST_SLIP, DIST_VELOCITY = 0, 1, 2, 3, 4
DIST_COLS = 7

EPS_T = 1e-9  # s: tolerance when comparing sample instants


@kernel(inline="always")
def _active(dist, t):
    return dist[2] - EPS_T <= t < dist[3] - EPS_T


@kernel(inline="always")
def kick_due(dist, t, dt):
    """Whether disturbance row ``dist`` is a kick that acts at the control step at ``t``.

    A kick acts once, at the first control step at or after its time.

    Parameters
    ----------
    dist : ndarray, shape (DIST_COLS,)
        One row of the disturbance table (type, robot, t0, t1, a, b, c).
    t : float
        Time of the control step (s).
    dt : float
        Control period (s).

    Returns
    -------
    bool
    """
    return int(dist[0]) == DIST_KICK and t >= dist[2] - EPS_T > t - dt


@kernel(inline="numba")
def apply_kicks(poses, b, t, dt, dists):
    """Displace the robots of run ``b`` kicked at the control step at ``t`` (stage 1).

    Parameters
    ----------
    poses : ndarray, shape (B, n, 3)
        True poses (m, m, rad), changed in place.
    b : int
        Run index.
    t, dt : float
        Time of the control step and control period (s).
    dists : ndarray, shape (R, DIST_COLS)
        The run's disturbance table.
    """
    for r in range(dists.shape[0]):
        dist = dists[r]
        if kick_due(dist, t, dt):
            i = int(dist[1])
            poses[b, i, 0] += dist[4]
            poses[b, i, 1] += dist[5]
            poses[b, i, 2] = wrap(poses[b, i, 2] + dist[6])


@kernel(inline="always")
def disturbance_effects(dists, i, t):
    """What the active disturbances do to robot ``i`` at time ``t`` (inside the plant).

    Parameters
    ----------
    dists : ndarray, shape (R, DIST_COLS)
        The run's disturbance table.
    i : int
        Robot index (0-based).
    t : float
        Time (s).

    Returns
    -------
    tuple
        (blocked: bool, right wheel factor, left wheel factor, vx m/s, vy m/s, ω rad/s):
        whether the robot is held, the slip factors on its wheel speeds and the additive
        world-frame velocity.
    """
    blocked = False
    fr = 1.0
    fl = 1.0
    vx = 0.0
    vy = 0.0
    wa = 0.0
    for r in range(dists.shape[0]):
        dist = dists[r]
        if int(dist[1]) != i or not _active(dist, t):
            continue
        kind = int(dist[0])
        if kind == DIST_BLOCK:
            blocked = True
        elif kind == DIST_SLIP:
            if dist[4] < 0.5:
                fr *= dist[5]
            else:
                fl *= dist[5]
        elif kind == DIST_VELOCITY:
            vx += dist[4]
            vy += dist[5]
            wa += dist[6]
    return blocked, fr, fl, vx, vy, wa
