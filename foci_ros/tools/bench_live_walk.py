"""``foci bench --live``: each built-in scene's default query walked in a live world (the
corridor's 6 m query through its doorway: the 3.1 m default has no room for three obstacles).

The robot follows the published trajectory (a perfect tracking controller) while a simulated
LiDAR (:class:`~foci_ros.tools.live_sim.LiveLidar`, 32 x 900 rays, 10 Hz, 0.2 m above the base)
sees the scene and obstacles the splat lacks. The loop is the node's, without DDS: every scan is
localized (:class:`~foci_ros.localization.MapLocalizer` seeded by the robot's odometry, which
drifts by a random walk of 5 mm and 0.1 degree per scan), placed with the localized pose and fed
to :meth:`foci_ros.live_world.LiveWorld.on_scan`; then :meth:`foci_ros.follow.GoalFollower.step`
runs (every scan is a 10 Hz replanning tick) with the measured state (the true state plus the
last localization error) and whatever it returns is "published". These are the objects and
calls the planner node makes in its scan callback and replanning loop.

Clock: simulated. A step runs on a clock that starts at the scan time and advances with the wall
time of the scan's processing, so its switch time, lateness and the reaction time are in wall
seconds; the robot moves on simulated time (scans stay 0.1 s apart whatever the computing took:
the node computes while the robot walks). The scans that fall due while a step computes are
processed as they fall due - in the solves' cancel checks, the live gate and between solver builds
(the node's scan thread) - so a reaction cancels a tick's replan and a build waits as in the node.

Runs per scene (randomized: positions, timing, seeds):

* ``free`` (20): a 0.4 x 0.6 x 1.2 m box appearing 2-3 m ahead of the robot on its path, a
  person-sized cylinder (r 0.25 m, 1.7 m) crossing the path at 1 m/s, and a box on the path that
  is there from the start and disappears later; placements are re-drawn until the boxes stand
  0.6 m from walls and pillars (1.3 m in the corridor's rooms), 1.5 m apart, and the planner finds a trajectory from the start
  in the scene plus both boxes (a free way exists). Success: the goal
  reached. After the last event (+ 6 s) a run whose executing trajectory is free in the true
  world to the goal is counted reached without walking the rest (the plain replanning walk is
  ``foci bench --replan``'s).
* ``blocked`` (5, quick 2): a box across every way (the corridor's doorway; a 0.4 m x room-wide
  wall elsewhere) appearing 2.5-3.5 m ahead; it disappears 3 s after the robot came to rest.
  Stopped safely: at rest before it without contact and the goal reported NO_VALID_PATH; then
  whether the goal resumed and was reached.

Judged against the TRUE world: ``colliding_published`` counts published trajectories that
collide, at their publish time, with the scene plus the true obstacles present then that a scan
had hit before (``colliding_published_any``: every obstacle present, also one no scan could see
yet: occluded, or appeared after the last scan); ``colliding_within_2s`` those whose first
colliding pose is less than 2 s (braking + live.stop_margin + a period) after publishing: the
obstacles by the project's independent check over :func:`~foci_ros.tools.live_sim.obstacle_gaussians`
and by the exact prism clearance, the scene by the planner's verdict (every published plan and
replan passed :meth:`World.check`, static scene included: asserted per publish) and, for stop
trajectories, by the scene's checker on their poses. ``colliding_seen`` counts those that collide
with the scanned parts of the true obstacles: every surface point a scan hit so far (5 cm
voxels), carried along with a moving obstacle to where it is at publish time; what no scan has
hit (the far stretch of a room-wide barrier beyond range or behind a pillar, the back of a box)
is unknown space there, as it is to any planner. ``colliding_known`` narrows that to the parts
the live layer had evidence of at publish time: hit within ``live.max_range`` no longer than
``live.decay_time`` ago (beyond, points are no evidence by design; older, they decayed), of
standing obstacles (the layer holds where a walking person was, not where it is): a collision
there is the planner's to answer for. ``colliding_by`` tallies each colliding publish
as (step kind / obstacle role / "known part", "scanned part", "scanned part, out of view" - a
walking person the last scan did not hit, its scanned surface carried to where it is now - or
"whole only"), ``colliding_first_hit_s`` the
median seconds from publishing to its first colliding pose. ``robot_collisions``: scans at which the
robot's box touched a true obstacle (``contacts_by_role``: those while moving, per obstacle
role). ``reaction_time_s``: from the first scan whose update found
the executing trajectory colliding with the live obstacles to the next published trajectory
(the reaction: around, or the stop; ``reaction_by_kind``: [count, median, p95] per kind of what
answered; ``reaction_near_p95_s``: the reactions to a collision found at most REACT_NEAR_S ahead,
where the answer's speed matters); ``avoid_time_s``: from the first scan holding 20 points of
a true obstacle the executing trajectory meets to the first published trajectory free of the
whole true obstacle (its unseen sides included).
``false_obstacle_fraction``: scan points of the static scene inside a live obstacle voxel after
their scan's update. ``update_time_s``: layer update + re-check (wall, median over every scan).
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from .live_sim import LIDAR_HEIGHT, LiveLidar, box, obstacle_clearance, obstacle_gaussians, person

SCAN_PERIOD = 0.1
#: voxel of the scanned surface kept per obstacle (the judge's "scanned parts"), metres
SEEN_VOXEL = 0.05
#: the query a scene is walked with where not its default one: the corridor's default (3.1 m
#: through the doorway) has no room for three obstacles; its 6 m query through the same doorway
QUERIES = {"corridor": ((-3.0, 0.0, 0.0), (3.0, 0.0, 0.0))}
#: the part of a published trajectory ``colliding_horizon`` judges: braking (0.7 s from 0.7 m/s at
#: 1 m/s^2) + live.stop_margin (1 s) + a replanning period, rounded up, seconds
HORIZON_S = 2.0
#: a reaction to a collision found at most this far ahead (seconds of the executing trajectory)
#: is one whose speed the robot needs: braking + live.stop_margin + a full plan, rounded up
REACT_NEAR_S = 3.0
#: odometry drift per scan (random walk): metres per axis, degrees of yaw
ODOM_DRIFT_M, ODOM_DRIFT_DEG = 0.005, 0.1


@dataclass
class RunLog:
    """What one walk recorded."""
    kind: str
    seed: int
    obstacles: list
    reached: bool = False
    fast_forwarded: bool = False
    stopped_safely: bool | None = None
    resumed: bool | None = None
    reported_blocked: bool = False
    abandoned: bool = False
    publishes: int = 0
    colliding_published: int = 0
    static_unchecked: int = 0
    colliding_horizon: int = 0
    colliding_any: int = 0
    robot_collisions: int = 0
    contacts_at_rest: int = 0
    colliding_kinds: list = field(default_factory=list)
    #: published trajectories colliding with the scanned parts of the true obstacles (see _judge)
    colliding_seen: int = 0
    colliding_seen_horizon: int = 0
    colliding_known: int = 0
    colliding_known_horizon: int = 0
    #: per colliding publish: (step kind, obstacle role, seconds to its first colliding pose,
    #: whole obstacle / scanned part) for the record
    collisions: list = field(default_factory=list)
    #: moving-robot contacts per obstacle role
    contacts_by_role: dict = field(default_factory=dict)
    min_true_clearance_m: float = math.inf
    #: per reaction: (seconds, the kind of step published, seconds from the detecting scan to
    #: the executing trajectory's collision)
    reaction_log: list = field(default_factory=list)
    avoid_times: list = field(default_factory=list)    # seconds
    kinds: dict = field(default_factory=dict)
    update_times: list = field(default_factory=list)
    scan_points: list = field(default_factory=list)
    world_times: list = field(default_factory=list)
    step_times: list = field(default_factory=list)
    static_points: int = 0
    false_points: int = 0
    late: int = 0
    loc_rejected: int = 0
    loc_error_m: float = 0.0
    sim_s: float = 0.0
    wall_s: float = 0.0
    note: str = ""

    @property
    def reactions(self) -> list[float]:
        """Seconds of each reaction (inf: never answered), from :attr:`reaction_log`."""
        return [x for x, _, _ in self.reaction_log]


def role(ob) -> str:
    """What an obstacle of the scenarios is: "person", "barrier", "appearing box", "vanishing box"."""
    if ob.kind == "cylinder":
        return "person"
    if ob.size[1] > 2.0:
        return "barrier"
    return "appearing box" if math.isfinite(ob.t_on) else "vanishing box"


def _points_in_robot(poses: np.ndarray, robot, pts: np.ndarray) -> np.ndarray:
    """(S,) bool: the robot's box at poses (S, 4) holds one of the points (P, 3)."""
    out = np.zeros(len(poses), dtype=bool)
    if not len(pts):
        return out
    half = 0.5 * np.asarray(robot.box_size, dtype=np.float64)
    off = np.asarray(robot.box_offset, dtype=np.float64)
    reach = float(np.linalg.norm(half) + np.linalg.norm(off))
    lo, hi = poses[:, :2].min(axis=0) - reach, poses[:, :2].max(axis=0) + reach
    pts = pts[np.all((pts[:, :2] >= lo) & (pts[:, :2] <= hi), axis=1)]
    if not len(pts):
        return out
    for i0 in range(0, len(poses), 64):
        ps = poses[i0:i0 + 64]
        c, sn = np.cos(ps[:, 3])[:, None], np.sin(ps[:, 3])[:, None]
        rx, ry = pts[None, :, 0] - ps[:, None, 0], pts[None, :, 1] - ps[:, None, 1]
        lx, ly = c * rx + sn * ry - off[0], -sn * rx + c * ry - off[1]
        lz = pts[None, :, 2] - ps[:, None, 2] - off[2]
        inside = (np.abs(lx) <= half[0]) & (np.abs(ly) <= half[1]) & (np.abs(lz) <= half[2])
        out[i0:i0 + 64] = inside.any(axis=1)
    return out


def _path_xy(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, 2) positions and (K,) arc lengths of a (K, 5) pose table."""
    xy = poses[:, 1:3]
    return xy, np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))]


def _at_arc(xy: np.ndarray, arc: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
    s = float(np.clip(s, 0.0, arc[-1]))
    i = int(np.clip(np.searchsorted(arc, s, side="right") - 1, 0, len(xy) - 2))
    f = (s - arc[i]) / max(arc[i + 1] - arc[i], 1e-12)
    d = xy[i + 1] - xy[i]
    return xy[i] + f * d, d / max(np.linalg.norm(d), 1e-12)


def _clear_of_scene(means: np.ndarray, xy: np.ndarray, radius: float) -> bool:
    m = means[(means[:, 2] > 0.1) & (means[:, 2] < 2.0)]
    return bool(np.min(np.linalg.norm(m[:, :2] - xy, axis=1)) > radius) if len(m) else True


def _has_way(planner, start: np.ndarray, goal: np.ndarray, obstacles, t: float, plan: bool = False) -> bool:
    """The scene plus the boxes present at t (as Gaussians) has a way: the A* grid has a path
    (and with ``plan`` the planner finds a trajectory from the start, standing)."""
    from ..guess import GuessError
    g = obstacle_gaussians([o for o in obstacles if o.kind == "box"], t)
    world = planner.world
    try:
        world.set_layer("oracle", g.means, g.covariances, g.opacities)
        planner.guess_path(start, goal, np.zeros(0, np.int64))
        return planner.plan(start, goal).success if plan else True
    except GuessError:
        return False
    finally:
        world.remove_layer("oracle")


def _room_span(p: np.ndarray, d: np.ndarray, built) -> float:
    """Distance from p (2,) back along -d (unit) to the scene's bounding box, metres."""
    lo, hi = (np.asarray(v[:2], dtype=np.float64) for v in built.scene.bounds())
    with np.errstate(divide="ignore"):
        t = np.where(-d > 0, (hi - p) / -d, np.where(-d < 0, (lo - p) / -d, np.inf))
    return float(np.min(t))


def free_scenario(planner, built, nominal: np.ndarray, rng: np.random.Generator) -> list:
    """The ``free`` run's obstacles on the nominal plan (poses (K, 5), t from 0)."""
    xy, arc = _path_xy(nominal)
    L = float(arc[-1])
    t_end = float(nominal[-1, 0])
    sc = planner.world.scene
    means = sc.means[sc.opacities >= planner.world.obstacle_opacity]      # no floaters
    clear = 1.3 if built.description.startswith("corridor") else 0.6
    speed = L / max(t_end, 1e-9)
    for _ in range(2000):
        # the box that vanishes: on the path ahead from the start, gone after 2-4 s of walking
        s_v = rng.uniform(0.15, 0.55) * L
        pv, hv = _at_arc(xy, arc, s_v)
        vanish = box(pv + rng.uniform(-0.15, 0.15) * np.array([-hv[1], hv[0]]),
                     yaw=math.atan2(hv[1], hv[0]), t_off=rng.uniform(2.0, 4.0))
        # the box that appears 2-3 m ahead of where the robot is at t_on
        t_on = rng.uniform(0.5, min(0.5 * t_end, 4.0))
        s_a = min(speed * t_on + rng.uniform(2.0, 3.0), L - 1.2)
        pa, ha = _at_arc(xy, arc, s_a)
        appear = box(pa + rng.uniform(-0.15, 0.15) * np.array([-ha[1], ha[0]]),
                     yaw=math.atan2(ha[1], ha[0]) + rng.uniform(-0.3, 0.3), t_on=t_on)
        # the person walking at 1 m/s, crossing the path 1.5-3 m ahead of where the robot would be
        # at t_x: in the room from t = 0 (or from its wall, where it is nearer than that), out of
        # it at the far wall
        t_x = rng.uniform(1.5, 4.0)
        s_p = min(speed * t_x + rng.uniform(1.5, 3.0), L - 0.8)
        pp, hp = _at_arc(xy, arc, s_p)
        n = np.array([-hp[1], hp[0]]) * (1.0 if rng.uniform() < 0.5 else -1.0)
        back, ahead = _room_span(pp, n, built) - 0.4, _room_span(pp, -n, built) - 0.4
        walker = person(pp, velocity=tuple(n), t_on=max(0.0, t_x - back), t_off=t_x + min(ahead, 2.5), t_ref=t_x)
        # the boxes clear of walls and pillars (the corridor: 1.3 m, >= 0.9 m between faces, not
        # right behind the doorway), 1.5 m apart; the planner oracle below decides the rest
        if not (_clear_of_scene(means, pa, clear) and _clear_of_scene(means, pv, clear)
                and np.linalg.norm(pa - pv) > 1.5):
            continue
        if not all(_clear_of_scene(means, walker.centre_xy(tt), 0.2) for tt in np.arange(t_x - 0.75, t_x + 0.8, 0.25)):
            continue
        if np.linalg.norm(pa - built.goal[:2]) < 1.0 or np.linalg.norm(pv - built.start[:2]) < 1.2:
            continue
        if not _has_way(planner, built.start, built.goal, [vanish, appear], t_on, plan=True):
            continue
        if not _has_way(planner, built.start, built.goal, [vanish], 0.0):
            continue
        return [appear, walker, vanish]
    raise RuntimeError("no free scenario found")


def blocked_scenario(built, nominal: np.ndarray, rng: np.random.Generator) -> list:
    """A box across every way, 2.5-3.5 m ahead of the robot when it appears (corridor: the
    doorway)."""
    xy, arc = _path_xy(nominal)
    L = float(arc[-1])
    speed = L / max(float(nominal[-1, 0]), 1e-9)
    t_on = rng.uniform(1.5, 2.5)                 # after the goal's first plan, the robot walking
    if built.description.startswith("corridor"):
        # the doorway (|y| < 0.4 at x = 0): a 0.4 x 0.9 box in it leaves no gap
        return [box((0.0, 0.0), size=(0.3, 0.9, 1.2), t_on=t_on)]
    s_b = min(speed * t_on + rng.uniform(2.5, 3.5), L - 1.5)
    pb, hb = _at_arc(xy, arc, s_b)
    lo, hi = built.scene.bounds()
    width = 2.0 * float(np.linalg.norm(np.asarray(hi[:2]) - np.asarray(lo[:2])))
    return [box(pb, size=(0.4, width, 1.2), yaw=math.atan2(hb[1], hb[0]), t_on=t_on)]


class _Robot:
    """The true robot: the executing trajectory (switching at each publish's switch time)."""

    def __init__(self, start: np.ndarray) -> None:
        self.start = start.copy()
        self.timeline: list[tuple[float, Any]] = []

    def switch(self, t_s: float, executing) -> None:
        before = [e for e in self.timeline if e[0] < t_s]
        self.timeline = before[-1:] + [(t_s, executing)]

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        ex = None
        for t_s, e in self.timeline:
            if t_s <= t:
                ex = e
        if ex is None:
            return self.start.copy(), np.zeros(4)
        pose, vel, _ = ex.state(t)
        return pose, vel


class _Scans:
    """The scan side of the node, in simulated time: each scan at its stamp from the robot's
    true pose, localized and put into the live world. Its wall time is the scan thread's (another
    core in the node): the worker's clock does not advance with it."""

    def __init__(self, run: RunLog, planner, built, obstacles: list, live, sim: LiveLidar, robot: "_Robot",
                 seed: int, localize: bool) -> None:
        from ..geometry import xyzyaw_to_matrix
        self.run, self.planner, self.obstacles, self.live, self.sim, self.robot = \
            run, planner, obstacles, live, sim, robot
        self.seed = seed
        self.rng = np.random.default_rng(seed + 1)
        self.T_bl = np.eye(4)
        self.T_bl[2, 3] = LIDAR_HEIGHT
        self.loc = None
        if localize:
            import dataclasses
            from ..localization import MapLocalizer
            lcfg = dataclasses.replace(planner.config.localization, lidar_to_base=tuple(self.T_bl.reshape(-1)))
            self.loc = MapLocalizer(planner.world.scene, lcfg)
            self.loc.set_pose(xyzyaw_to_matrix(built.start))
        self.drift = np.zeros(4)
        self.err = np.zeros(4)              # localization error (estimate - true) of the last scan
        self.k = 0                          # next scan index
        self.wall = 0.0                     # wall seconds spent here (excluded from the worker's clock)
        self.visible: dict[int, float] = {}  # obstacle -> first scan stamp holding >= 20 of its points
        self.seen = [0] * len(obstacles)     # points of each obstacle scanned so far
        self.in_view = [False] * len(obstacles)  # the last scan hit it
        #: per obstacle: its scanned surface so far, (P, 3) voxel centres (SEEN_VOXEL) relative to
        #: its footprint centre (they move with it)
        self.seen_local = [np.zeros((0, 3)) for _ in obstacles]
        #: per obstacle: the part the live layer had evidence of, surface voxels (SEEN_VOXEL keys
        #: (K, 3) relative to its footprint centre) hit within live.max_range, and when last
        self.known_keys = [np.zeros((0, 3), dtype=np.int64) for _ in obstacles]
        self.known_t = [np.zeros(0) for _ in obstacles]
        self.react_scan: float | None = None  # stamp of the scan that asked for a reaction
        self.react_at: float | None = None
        self.react_ahead: float = math.inf    # seconds from that scan to the collision it found

    @property
    def next_stamp(self) -> float:
        return self.k * SCAN_PERIOD

    def until(self, t: float, stop_on_react: bool = True, apply: bool = True) -> float | None:
        """Process every scan stamped <= t; with ``stop_on_react`` stop after the first that sets
        the live world's react event and return when its processing ended (stamp + chain).
        ``apply`` False: the obstacles are staged only (called inside a step: the World's lock is
        reentrant, and the node's scan thread could not apply them under a running solve)."""
        while self.next_stamp <= t + 1e-9:
            done = self._one(apply)
            if stop_on_react and self.live.react.is_set():
                return done
        return None

    def known_local(self, t: float) -> list[np.ndarray]:
        """Per standing obstacle: (K, 3) voxel centres (relative to its footprint centre) hit
        within live.max_range no longer than live.decay_time before t: what the layer had
        evidence of. A moving one's is empty: the layer holds where it was seen, not where it is."""
        keep = self.planner.config.live.decay_time
        return [(k[tk >= t - keep] + 0.5) * SEEN_VOXEL if not any(ob.velocity) else np.zeros((0, 3))
                for k, tk, ob in zip(self.known_keys, self.known_t, self.obstacles)]

    def _one(self, apply: bool = True) -> float:
        from ..geometry import wrap_angle, xyzyaw_to_matrix
        from ..live_static import pack_keys
        w0 = time.perf_counter()
        run, planner = self.run, self.planner
        t = self.next_stamp
        self.k += 1
        true_pose, _ = self.robot.state(t)
        T_lidar = xyzyaw_to_matrix(true_pose) @ self.T_bl
        pts_l, lab = self.sim.scan(T_lidar, t, return_labels=True, seed=self.seed * 10007 + self.k)
        w1 = time.perf_counter()                       # the node's chain starts with the message
        self.drift[:2] += self.rng.normal(0.0, ODOM_DRIFT_M, 2)
        self.drift[3] += math.radians(ODOM_DRIFT_DEG) * self.rng.normal()
        est = true_pose + self.drift
        if self.loc is not None:
            res = self.loc.update(pts_l, stamp=t, odom_pose=xyzyaw_to_matrix(true_pose + self.drift))
            if res.accepted:
                est = res.pose_xyzyaw.copy()
                est[2] = true_pose[2]
            else:
                run.loc_rejected += 1
        err = est - true_pose
        err[3] = wrap_angle(err[3])
        self.err = err
        run.loc_error_m = max(run.loc_error_m, float(np.linalg.norm(err[:2])))
        T_est = xyzyaw_to_matrix(est) @ self.T_bl
        pts = pts_l @ T_est[:3, :3].T + T_est[:3, 3]
        up = self.live.on_scan(pts, T_est[:3, 3], t, base_pose=est, apply=apply)
        if up.collision is not None and self.react_scan is None:
            self.react_scan = t               # the first scan whose obstacles meet the executing trajectory
            self.react_ahead = float(up.collision.time) - t
        chain = time.perf_counter() - w1
        run.update_times.append(up.time_s)
        run.scan_points.append(len(pts))
        if up.applied:
            run.world_times.append(up.world_time_s)
        ids = self.live.obstacles().ids
        st = lab == -1
        for j, ob in enumerate(self.obstacles):
            sel = lab == j
            n_j = int(np.count_nonzero(sel))
            self.seen[j] += n_j
            self.in_view[j] = n_j > 0
            if n_j:
                w = pts_l[sel] @ T_lidar[:3, :3].T + T_lidar[:3, 3]
                w[:, :2] -= ob.centre_xy(t)
                keys = np.unique(np.floor(w / SEEN_VOXEL).astype(np.int64), axis=0)
                both = np.unique(np.r_[np.floor(self.seen_local[j] / SEEN_VOXEL).astype(np.int64), keys], axis=0)
                self.seen_local[j] = (both + 0.5) * SEEN_VOXEL
                near = np.linalg.norm(pts_l[sel], axis=1) <= planner.config.live.max_range
                if near.any():
                    kn = np.unique(np.floor(w[near] / SEEN_VOXEL).astype(np.int64), axis=0)
                    u, inv = np.unique(np.r_[self.known_keys[j], kn], axis=0, return_inverse=True)
                    tt = np.full(len(u), -math.inf)
                    np.maximum.at(tt, inv.reshape(-1), np.r_[self.known_t[j], np.full(len(kn), t)])
                    self.known_keys[j], self.known_t[j] = u, tt
        run.static_points += int(st.sum())
        if len(ids):
            keys = pack_keys(np.floor(pts[st] / planner.config.live.voxel_size).astype(np.int64))
            run.false_points += int(np.isin(keys, ids).sum())
        clr = float(obstacle_clearance(true_pose[None], planner.robot, self.obstacles, t)[0])
        run.min_true_clearance_m = min(run.min_true_clearance_m, clr)
        run.robot_collisions += int(clr <= 0.0)
        if clr <= 0.0 and np.linalg.norm(self.robot.state(t)[1][:2]) < 0.05:
            run.contacts_at_rest += 1          # walked into by the person while standing
        elif clr <= 0.0:
            for ob in self.obstacles:
                if float(obstacle_clearance(true_pose[None], planner.robot, [ob], t)[0]) <= 0.0:
                    run.contacts_by_role[role(ob)] = run.contacts_by_role.get(role(ob), 0) + 1
        # reactions: an obstacle the executing trajectory meets, now seen
        ex = self.live.executing()
        for j, ob in enumerate(self.obstacles):
            if j in self.visible or ex is None or not ob.present(t) or int((lab == j).sum()) < 20:
                continue
            sel = ex[0] >= t
            if sel.any() and float(obstacle_clearance(ex[1][sel], planner.robot, [ob], t).min()) <= 0.0:
                self.visible[j] = t
        self.wall += time.perf_counter() - w0
        return t + chain


class _Clock:
    """The worker's clock: simulated seconds that advance with its own wall time (not the scan
    thread's)."""

    def __init__(self, scans: _Scans) -> None:
        self.scans = scans
        self.t0 = 0.0
        self.w0 = 0.0
        self.x0 = 0.0

    def start(self, t: float) -> None:
        self.t0, self.w0, self.x0 = t, time.perf_counter(), self.scans.wall

    def __call__(self) -> float:
        return self.t0 + (time.perf_counter() - self.w0) - (self.scans.wall - self.x0)


def _catch_up_live(live, scans_ref: list, clock_ref: list):
    """The live world with its gate seeing the scans that arrived while the worker computed (the
    node's scan thread runs meanwhile)."""
    gate = live.gate

    def caught_up_gate(times, poses, min_clearance=None):
        if scans_ref and clock_ref:
            scans_ref[0].until(clock_ref[0](), stop_on_react=False, apply=False)
        return gate(times, poses, min_clearance)

    live.gate = caught_up_gate
    return live


def walk(planner, built, obstacles: list, *, kind: str, seed: int, shared_static, sim: LiveLidar,
         localize: bool = True, max_sim_s: float = 120.0, log: Callable[[str], None] | None = None,
         debug: bool = False) -> RunLog:
    """One walk (module doc)."""
    from ..follow import GoalFollower, plan_gated
    from ..live_world import LiveWorld
    cfg = planner.config
    run = RunLog(kind, seed, [dict(o.__dict__) for o in obstacles])
    world = planner.world
    world.remove_layer("live")
    scans_ref: list = []
    clock_ref: list = []
    live = _catch_up_live(LiveWorld(world, cfg, prepare=False, static=shared_static), scans_ref, clock_ref)
    sim.obstacles = obstacles
    robot = _Robot(built.start)
    scans = _Scans(run, planner, built, obstacles, live, sim, robot, seed, localize)
    clock = _Clock(scans)
    scans_ref.append(scans)
    clock_ref.append(clock)
    t_last_event = max([o.t_on for o in obstacles if math.isfinite(o.t_on)]
                       + [o.t_off for o in obstacles if math.isfinite(o.t_off)] + [4.0 if kind == "static" else 0.0])
    wall0 = time.perf_counter()
    period = SCAN_PERIOD

    def measured(tq: float) -> tuple[np.ndarray, np.ndarray]:
        p, vel = robot.state(tq)
        return p + scans.err, vel

    # the goal's first plan once the layer holds three scans (the robot standing)
    scans.until(0.2, stop_on_react=False)
    clock.start(0.25)
    for _ in range(3):                    # as the node: planned again when the gate refuses it
        t0 = clock() + 0.5
        r, coll = plan_gated(planner, live, built.start, built.goal, t0)
        if not r.success or coll is None:
            break
    if not r.success or coll is not None:
        run.note = f"first plan failed: {r.code} {r.message}" + (" (live gate)" if coll is not None else "")
        return _done(run, live, world, wall0, log, built, kind, seed, 0.0)
    follower = GoalFollower(planner, r, t0, goal=built.goal, live=live, replan_rate=lambda: 1.0 / period)
    robot.switch(t0, follower.executing)
    _judge(run, r, t0, clock(), obstacles, planner, world.checker, "first", seen=scans.seen,
           seen_local=scans.seen_local, known_local=scans.known_local(clock()), in_view=scans.in_view)
    follower.prepare()
    next_tick = clock() + period
    rest_at = None
    t = clock()
    step = None
    n_bad = run.colliding_published

    def poll() -> bool:
        """The node's scan thread while the worker computes: the scans stamped by the worker's
        now are processed (they stage obstacles and may ask for a reaction); True while a
        reaction is asked."""
        scans.until(clock(), stop_on_react=True, apply=False)
        return live.react.is_set()

    while True:
        if live.react.is_set():                     # asked while the last step ran: at once
            woke = t
        else:
            woke = scans.until(next_tick)           # idle until the tick or a reaction
        tick = woke is None
        t = max(next_tick if tick else woke, t)     # the worker's time never runs back
        clock.start(t)
        again = True
        while again:
            step = follower.step(clock, measured, tick=tick, cancel=lambda: poll() and tick)
            again = step.again
            run.step_times.append(step.time_s)
            if debug:
                print(f"      t {t:5.2f} {step.action:7} {step.kind:7} {step.code} {clock() - t:.3f}s "
                      f"[live {live.layer.size()}] "
                      f"{'late ' if step.late else ''}{step.reason[:150]} {' | '.join(step.tried)[:200]}")
            if step.action == "publish":
                t_pub = clock()
                run.publishes += 1
                run.kinds[step.kind] = run.kinds.get(step.kind, 0) + 1
                run.late += int(step.late)
                robot.switch(step.t_s, follower.executing)
                free_of = _judge(run, step.plan, step.t_s, t_pub, obstacles, planner, world.checker, step.kind,
                                 seen=scans.seen, debug=debug, seen_local=scans.seen_local,
                                 known_local=scans.known_local(t_pub), in_view=scans.in_view)
                if run.colliding_published > n_bad:
                    n_bad = run.colliding_published
                    run.colliding_kinds.append(step.kind)
                if scans.react_scan is not None:     # the reaction: the first publish after it
                    run.reaction_log.append((t_pub - scans.react_scan, step.kind, scans.react_ahead))
                    scans.react_scan = None
                for j, t_seen in list(scans.visible.items()):
                    if t_seen is not None and free_of[j]:
                        run.avoid_times.append(t_pub - t_seen)
                        scans.visible[j] = None          # answered (not counted again)
            if step.blocked:
                run.reported_blocked = True
            if step.action == "finish":
                break
        if step.action == "finish":
            run.reached = step.kind == "goal"
            run.abandoned = step.kind == "stop"
            break
        follower.prepare(stop=poll)                  # the worker builds the next solver now
        t = clock()
        next_tick = max(next_tick + period, t) if tick else max(next_tick, t)
        # blocked runs: the barrier leaves 3 s after the robot came to rest
        if kind == "blocked" and follower.stopped and rest_at is None:
            _, vel = robot.state(t)
            if np.linalg.norm(vel[:2]) < 1e-3:
                rest_at = t
                run.stopped_safely = bool(run.reported_blocked and run.robot_collisions == 0
                                          and run.min_true_clearance_m > 0.0)
                for ob in obstacles:
                    object.__setattr__(ob, "t_off", t + 3.0)
                t_last_event = t + 3.0
        # fast-forward: the events are over and the rest of the way is free in the true world
        if t > t_last_event + 6.0 and not follower.stopped and (kind != "blocked" or rest_at is not None):
            ex = live.executing()
            sel = ex[0] >= t if ex is not None else None
            if ex is not None and sel.any() and \
                    float(obstacle_clearance(ex[1][sel], planner.robot, obstacles, t).min()) > 0.0:
                run.reached = run.fast_forwarded = True
                break
        if t > max_sim_s:
            run.note = "time limit"
            break
    if kind == "blocked" and run.stopped_safely is None:
        run.stopped_safely = False
    run.resumed = run.reached if kind == "blocked" else None
    run.avoid_times += [math.inf for v in scans.visible.values() if v is not None]    # never avoided
    if scans.react_scan is not None:
        run.reaction_log.append((math.inf, "", scans.react_ahead))                    # never answered
    return _done(run, live, world, wall0, log, built, kind, seed, t)


def _done(run: RunLog, live, world, wall0: float, log, built, kind: str, seed: int, t: float) -> RunLog:
    run.sim_s = t
    run.wall_s = time.perf_counter() - wall0
    live.close()
    world.remove_layer("live")
    if log:
        log(f"    {built.description.split(':')[0]} {kind} seed {seed}: reached {run.reached}"
            f"{' (ff)' if run.fast_forwarded else ''}, stopped_safely {run.stopped_safely}, blocked "
            f"{run.reported_blocked}, publishes {run.publishes} {run.kinds}, colliding {run.colliding_published} "
            f"{run.colliding_kinds} ({run.colliding_horizon} within {HORIZON_S:g} s; {run.colliding_seen} with "
            f"scanned parts), "
            f"contacts {run.robot_collisions} ({run.contacts_at_rest} at rest), reactions {[round(x, 3) for x in run.reactions]}, loc err "
            f"{run.loc_error_m:.3f} m, late {run.late}, sim {run.sim_s:.1f} s, wall {run.wall_s:.1f} s {run.note}")
    return run


def _judge(run: RunLog, plan, t_s: float, t_pub: float, obstacles: list, planner, static_checker,
           kind: str, seen: Sequence[int] | None = None, debug: bool = False,
           seen_local: Sequence[np.ndarray] | None = None,
           known_local: Sequence[np.ndarray] | None = None,
           in_view: Sequence[bool] | None = None) -> list[bool]:
    """Count a published trajectory that collides with the true world at its publish time:
    ``colliding_published`` over the obstacles present then that some scan before it had hit
    (``seen``: points per obstacle so far; one no scan reached, appeared after the last one or
    occluded, is no planner's to avoid), ``colliding_any`` over every obstacle present.
    ``in_view``: per obstacle, the last scan hit it (a walking person out of view is tallied
    "out of view": its scanned surface is carried to where it is now, which no sensor shows).
    Returns, per obstacle, whether the trajectory is free of it."""
    from ..check import ClearanceChecker
    poses = plan.poses[:, 1:]
    present_any = [o for o in obstacles if o.present(t_pub)]
    hit_any = np.zeros(len(poses), dtype=bool)
    if present_any:
        hit_any = obstacle_clearance(poses, planner.robot, present_any, t_pub) <= 0.0
    run.colliding_any += int(hit_any.any() or (kind != "stop" and not plan.collision_free))
    present = [o for j, o in enumerate(obstacles) if o.present(t_pub) and (seen is None or seen[j] >= 10)]
    hit = np.zeros(len(poses), dtype=bool)
    if present:
        exact = obstacle_clearance(poses, planner.robot, present, t_pub)
        g = obstacle_gaussians(present, t_pub)
        chk = ClearanceChecker(g, planner.robot, sigma_extent=planner.config.check.sigma_extent,
                               min_opacity=0.0, search_margin=0.05, brute_force_max=16)
        hit = (exact <= 0.0) | (chk.check(poses).clearances <= 0.0)
    if kind == "stop":
        hit |= static_checker.check(poses).clearances <= 0.0
    elif not plan.collision_free:
        hit[:] = True
    bad = bool(hit.any())
    run.colliding_published += int(bad)
    if bad and t_s + plan.poses[int(np.argmax(hit)), 0] - t_pub <= HORIZON_S:
        run.colliding_horizon += 1
    # the scanned parts: the surface points scans hit so far, where the obstacle is now (a
    # person carries what was seen of it; an unseen stretch of a barrier counts no more than
    # unseen space)
    seen_hit = np.zeros(len(poses), dtype=bool)
    known_hit = np.zeros(len(poses), dtype=bool)
    # per obstacle present: the exact clearance of every pose (S,), computed once
    per_ob = {j: obstacle_clearance(poses, planner.robot, [o], t_pub) for j, o in enumerate(obstacles)
              if o.present(t_pub)}
    for j, o in enumerate(obstacles):
        if j not in per_ob:
            continue
        in_j = np.zeros(len(poses), dtype=bool)
        if seen_local is not None and len(seen_local[j]):
            pts = seen_local[j].copy()
            pts[:, :2] += o.centre_xy(t_pub)
            in_j = _points_in_robot(poses, planner.robot, pts)
            seen_hit |= in_j
        kn_j = np.zeros(len(poses), dtype=bool)
        if known_local is not None and len(known_local[j]) and in_j.any():
            pts = known_local[j].copy()
            pts[:, :2] += o.centre_xy(t_pub)
            kn_j = _points_in_robot(poses, planner.robot, pts)
            known_hit |= kn_j
        whole = per_ob[j] <= 0.0
        if (whole.any() and present and o in present) or in_j.any():
            first = np.flatnonzero(whole | in_j)[0]
            run.collisions.append((kind, role(o), round(float(t_s + plan.poses[first, 0] - t_pub), 2),
                                   "known part" if kn_j.any() else
                                   ("scanned part" if in_view is None or in_view[j] or not any(o.velocity)
                                    else "scanned part, out of view") if in_j.any() else "whole only"))
    # the scene's part (a stop by the scene's checker, a plan by the planner's verdict) counts
    # in every narrowing
    if kind == "stop":
        scene_hit = static_checker.check(poses).clearances <= 0.0
    else:
        scene_hit = np.full(len(poses), not plan.collision_free)
    for name, h in (("seen", seen_hit | scene_hit), ("known", known_hit | scene_hit)):
        if h.any():
            setattr(run, f"colliding_{name}", getattr(run, f"colliding_{name}") + 1)
            late = t_s + plan.poses[int(np.argmax(h)), 0] - t_pub <= HORIZON_S
            setattr(run, f"colliding_{name}_horizon", getattr(run, f"colliding_{name}_horizon") + int(late))
    if bad and debug:
        per = [float(per_ob[j].min()) if j in per_ob else math.inf for j in range(len(obstacles))]
        print(f"      colliding {kind} published at {t_pub:.2f} (t_s {t_s:.2f}), first colliding sample "
              f"{t_s + plan.poses[int(np.argmax(hit)), 0] - t_pub:.2f} s later: clearance per obstacle "
              f"{np.round(per, 3)}, planner's verdict collision-free {plan.collision_free}")
    return [j not in per_ob or float(per_ob[j].min()) > 0.0 for j in range(len(obstacles))]


# ----------------------------------------------------------------------------- the benchmark
def _tally(items) -> dict[str, int]:
    out: dict[str, int] = {}
    for k in items:
        out[k] = out.get(k, 0) + 1
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def _group(pairs) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for k, x in pairs:
        out.setdefault(k or "never", []).append(x)
    return out


def _pct(values: Sequence[float], q: float) -> float | None:
    vals = [v for v in values if math.isfinite(v)]
    return float(np.percentile(vals, q)) if vals else None


def scene_record(name: str, runs: list[RunLog], static: RunLog | None, machine: str) -> dict[str, Any]:
    """The ``live`` record of one scene from its walks (module doc)."""
    free = [r for r in runs if r.kind == "free"]
    blocked = [r for r in runs if r.kind == "blocked"]
    every = runs + ([static] if static is not None else [])
    reactions = [x for r in runs for x in r.reactions]
    avoids = [x for r in runs for x in r.avoid_times]
    blocked = [r for r in blocked if not r.note.startswith("first plan")]   # the barrier came first
    updates = [x for r in every for x in r.update_times]
    kinds: dict[str, int] = {}
    for r in every:
        for k, n in r.kinds.items():
            kinds[k] = kinds.get(k, 0) + n
    pubs = sum(r.publishes for r in every)
    return {
        "variant": "live", "scene": name, "machine": machine, "runs": len(free),
        "success": (sum(r.reached for r in free) / len(free)) if free else None,
        "fast_forwarded": sum(r.fast_forwarded for r in free),
        "blocked_runs": len(blocked),
        "stopped_safely": (sum(bool(r.stopped_safely) for r in blocked) / len(blocked)) if blocked else None,
        "resumed": (sum(bool(r.resumed) for r in blocked) / len(blocked)) if blocked else None,
        "colliding_published": sum(r.colliding_published for r in every),
        "colliding_within_2s": sum(r.colliding_horizon for r in every),
        "colliding_published_any": sum(r.colliding_any for r in every),
        "colliding_kinds": sorted(k for r in every for k in r.colliding_kinds),
        "colliding_seen": sum(r.colliding_seen for r in every),
        "colliding_seen_within_2s": sum(r.colliding_seen_horizon for r in every),
        "colliding_known": sum(r.colliding_known for r in every),
        "colliding_known_within_2s": sum(r.colliding_known_horizon for r in every),
        "colliding_by": _tally(" / ".join(str(x) for x in (c[0], c[1], c[3])) for r in every for c in r.collisions),
        "colliding_first_hit_s": _pct([c[2] for r in every for c in r.collisions], 50),
        "contacts_by_role": _tally(k for r in every for k, n in r.contacts_by_role.items() for _ in range(n)),
        "robot_contacts": sum(r.robot_collisions - r.contacts_at_rest for r in every),
        "contacts_at_rest": sum(r.contacts_at_rest for r in every),
        "reaction_time_s": _pct(reactions, 50), "reaction_time_p95_s": _pct(reactions, 95),
        "reactions": len(reactions), "reactions_never": sum(not math.isfinite(x) for x in reactions),
        # what answered the reactions: kind -> [count, median s, p95 s]; and the reactions to a
        # collision found within REACT_NEAR_S of its scan (where the answer's speed matters)
        "reaction_by_kind": {k: [len(v), _pct(v, 50), _pct(v, 95)] for k, v in _group(
            (k, x) for r in runs for x, k, _ in r.reaction_log).items()},
        "reaction_near_p95_s": _pct([x for r in runs for x, _, a in r.reaction_log if a <= REACT_NEAR_S], 95),
        "reactions_near": sum(a <= REACT_NEAR_S for r in runs for _, _, a in r.reaction_log),
        "avoid_time_s": _pct(avoids, 50), "avoid_time_p95_s": _pct(avoids, 95),
        "avoid_never": sum(not math.isfinite(x) for x in avoids),
        "false_obstacle_fraction": (static.false_points / max(static.static_points, 1)) if static else None,
        "false_obstacle_fraction_obstacle_runs": sum(r.false_points for r in runs) / max(sum(r.static_points for r in runs), 1),
        "update_time_s": _pct(updates, 50), "update_time_p95_s": _pct(updates, 95),
        "world_update_time_s": _pct([x for r in every for x in r.world_times], 50),
        "scan_points": float(np.mean([x for r in every for x in r.scan_points])) if any(r.scan_points for r in every) else None,
        "publishes": kinds, "late_fraction": (sum(r.late for r in every) / pubs) if pubs else None,
        "step_time_s": _pct([x for r in every for x in r.step_times], 50),
        "loc_error_max_m": max((r.loc_error_m for r in every), default=None),
        "loc_rejected": sum(r.loc_rejected for r in every),
        "abandoned": sum(r.abandoned for r in every),
        "first_plan_failures": sum(r.note.startswith("first plan") for r in every),
        "time_limits": sum(r.note == "time limit" for r in every),
        "sim_s": sum(r.sim_s for r in every), "wall_s": sum(r.wall_s for r in every),
        "seeds": [r.seed for r in runs],
    }


def bench_live(names: Sequence[str], *, n_free: int = 20, n_blocked: int = 5, device: str = "cpu",
               config_path: str | None = None, machine: str = "", localize: bool = True, seed0: int = 0,
               max_sim_s: float = 120.0, log: Callable[[str], None] = print) -> list[dict[str, Any]]:
    """Every named built-in scene: one static walk, ``n_free`` free runs and ``n_blocked`` blocked
    runs (seeds seed0 + k); one ``live`` record per scene."""
    from .. import scenes
    from ..live import LiveLayer
    from ..planner import Planner
    from .bench_common import default_config
    out = []
    for name in names:
        built = scenes.build(name, seed=0)
        if name in QUERIES:
            (sx, sy, syaw), (gx, gy, gyaw) = QUERIES[name]
            built = dataclasses.replace(built, start=np.array([sx, sy, scenes.PLANNING_HEIGHT, syaw]),
                                        goal=np.array([gx, gy, scenes.PLANNING_HEIGHT, gyaw]))
        cfg = default_config(device, config_path)
        planner = Planner(built.scene, cfg)
        t0 = time.perf_counter()
        shared = LiveLayer(planner.world.scene, cfg.live, sigma_extent=cfg.check.sigma_extent,
                           min_opacity=planner.world.obstacle_opacity).static
        shared.prepare()                  # the node builds it in the background at map load
        log(f"  {name}: explained grid prepared in {time.perf_counter() - t0:.1f} s")
        nominal = planner.plan(built.start, built.goal).poses
        sim = LiveLidar(built.mesh_vertices, built.mesh_triangles)
        kw = dict(shared_static=shared, sim=sim, localize=localize, log=log, max_sim_s=max_sim_s)
        static = walk(planner, built, [], kind="static", seed=seed0, **kw)
        runs = []
        for k in range(n_free):
            rng = np.random.default_rng(seed0 + 1000 + k)
            runs.append(walk(planner, built, free_scenario(planner, built, nominal, rng), kind="free",
                             seed=seed0 + k, **kw))
        for k in range(n_blocked):
            rng = np.random.default_rng(seed0 + 2000 + k)
            runs.append(walk(planner, built, blocked_scenario(built, nominal, rng), kind="blocked",
                             seed=seed0 + 100 + k, **kw))
        rec = scene_record(name, runs, static, machine)
        out.append(rec)
        log(one_line(rec))
    return out


def _f(v: Any, fmt: str = "{:.3f}") -> str:
    return "-" if v is None else fmt.format(v)


def one_line(r: dict) -> str:
    return (f"  {r['scene']}: success {_f(r['success'], '{:.2f}')} of {r['runs']}, stopped safely "
            f"{_f(r['stopped_safely'], '{:.2f}')} of {r['blocked_runs']} (resumed {_f(r['resumed'], '{:.2f}')}), "
            f"colliding published {r['colliding_published']} ({r['colliding_within_2s']} within 2 s, "
            f"{r['colliding_published_any']} with unseen obstacles; {r['colliding_seen']} with scanned parts, "
            f"{r['colliding_seen_within_2s']} within 2 s; {r.get('colliding_known', 0)} with parts in the layer's "
            f"reach, {r.get('colliding_known_within_2s', 0)} within 2 s), contacts "
            f"{r['robot_contacts']} moving / {r['contacts_at_rest']} at rest, reaction median "
            f"{_f(r['reaction_time_s'])} s p95 {_f(r['reaction_time_p95_s'])} s ({r['reactions_never']} never; "
            f"{r.get('reactions_near', 0)} within {REACT_NEAR_S:g} s: p95 {_f(r.get('reaction_near_p95_s'))} s), "
            f"false {_f(r['false_obstacle_fraction'], '{:.5f}')}, update {_f(r['update_time_s'])} s")


def markdown_table(records: Sequence[dict]) -> str:
    lines = ["| scene | runs | success | blocked runs | stopped safely | resumed | colliding published (within 2 s; unseen too) | colliding with scanned parts (within 2 s) | "
             "colliding with known parts (within 2 s) | contacts moving / at rest | reaction median s | reaction p95 s | around the whole obstacle median s | "
             "false obstacle fraction | update median s (p95) | World update s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        if r.get("variant") != "live":
            continue
        lines.append(f"| {r['scene']} | {r['runs']} | {_f(r['success'], '{:.2f}')} | {r['blocked_runs']} | "
                     f"{_f(r['stopped_safely'], '{:.2f}')} | {_f(r['resumed'], '{:.2f}')} | "
                     f"{r['colliding_published']} ({r['colliding_within_2s']}; {r['colliding_published_any']}) | "
                     f"{r['colliding_seen']} ({r['colliding_seen_within_2s']}) | "
                     f"{r.get('colliding_known', '-')} ({r.get('colliding_known_within_2s', '-')}) | "
                     f"{r['robot_contacts']} / "
                     f"{r['contacts_at_rest']} | {_f(r['reaction_time_s'])} | {_f(r['reaction_time_p95_s'])} | "
                     f"{_f(r['avoid_time_s'])} | "
                     f"{_f(r['false_obstacle_fraction'], '{:.5f}')} | {_f(r['update_time_s'])} "
                     f"({_f(r['update_time_p95_s'])}) | {_f(r['world_update_time_s'])} |")
    return "\n".join(lines) + "\n"


def live_cli(args, devices: Sequence[str], machine: str) -> int:
    """The ``--live`` branch of ``foci bench`` (``args`` from its parser)."""
    import json
    import os
    from pathlib import Path
    from .bench_live import KITTI_DIR, run_kitti_layer
    quick = args.quick
    names = args.scenes or (["corridor", "pillars"] if quick else ["corridor", "pillars", "hall"])
    n_free = args.live_runs or (3 if quick else 20)
    n_blocked = args.live_blocked if args.live_blocked is not None else (1 if quick else 5)
    load0 = [round(v, 2) for v in os.getloadavg()]
    t0 = time.perf_counter()
    print(f"bench: live walks on {devices[0]}: {' '.join(names)} ({n_free} free + {n_blocked} blocked runs each, "
          f"localization {'on' if not args.live_no_localization else 'off'})")
    records = bench_live(names, n_free=n_free, n_blocked=n_blocked, device=devices[0], config_path=args.config,
                         machine=machine, localize=not args.live_no_localization)
    kitti = []
    if not quick and KITTI_DIR.is_dir():
        print("bench: the live layer on the real KITTI scans (map = scan 000000)")
        kitti = run_kitti_layer(KITTI_DIR)
        for r in kitti:
            print(f"  kitti max_range {r['max_range']:g} m: " + "; ".join(
                f"scan {i}: {x['obstacles']} obstacles ({x['obstacles_also_before']} held before), "
                f"{100 * x['unexplained_fraction']:.2f} % unexplained, {x['cpu_ms']:.0f} ms"
                for i, x in enumerate(r["scans"])))
    load1 = [round(v, 2) for v in os.getloadavg()]
    print()
    print(f"machine: {machine}; load average at start {load0}, at end {load1}; {time.perf_counter() - t0:.0f} s")
    print(markdown_table(records))
    if args.json:
        for r in records:
            r.update(load_avg_start=load0, load_avg_end=load1)
        Path(args.json).write_text(json.dumps({"records": records, "kitti": kitti}, indent=1, default=float))
        print(f"bench: wrote {args.json} ({len(records)} records)")
    return 0 if all(r["success"] is not None for r in records) else 1
