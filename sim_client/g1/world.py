"""Physical walls for the G1 scene, wall contacts, and the robot's measured footprint.

Section VI-D's maps become MuJoCo geoms so that touching a wall has consequences (the paper:
"collisions often lead to falling or getting stuck"). The scene is the assets' ``scene.xml``
edited with ``mujoco.MjSpec``; each obstacle becomes one static geom of the world body, named
``wall_<i>`` (``i`` = its index in the scenario), ``wall_height`` tall, standing on the floor:

* box: a box geom (same centre, size, yaw);
* circle: a vertical cylinder;
* convex polygon: an extruded prism mesh (MuJoCo collides with its convex hull, which is the
  polygon itself since the API only allows convex polygons);
* segment: a thin box ``SEGMENT_THICKNESS`` (2 cm) thick centred on the segment. The MPC treats
  segments as walls without thickness, so a robot can be 1 cm from a segment for the MPC and
  already touching it physically; scenario files therefore prefer boxes.

World geoms do not collide with each other (same body), so walls only collide with the robot.

The measured footprint (:func:`measure_footprint`): the planar projection of every collision
geom of the robot (mesh vertices, or the primitive's bounding points) in the pelvis' heading
frame, over a short straight walk, covered by ``k`` equal circles along the heading; the gait's
lateral and forward sway of the pelvis about its smoothed path is added to the radius. The
result is stored in ``constants.G1_MEASURED_FOOTPRINT`` (robot constants live there).
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from sim_client.g1 import constants as C
from sim_client.g1.assets import resolve_dir
from sim_client.g1.sim import G1BatchSim, configure_model

SEGMENT_THICKNESS = 0.02  # m: physical thickness of a "segment" wall
WALL_PREFIX = "wall_"


def build_model(
    obstacles: list[dict[str, Any]],
    assets_dir: str | os.PathLike[str] | None = None,
    wall_height: float = 1.2,
    pd: str = "engine",
):
    """The G1 scene with one static geom per obstacle, set up for ``pd`` (see the module doc)."""
    import mujoco

    spec = mujoco.MjSpec.from_file(str(resolve_dir(assets_dir) / C.SCENE_XML))
    rgba = [0.55, 0.35, 0.25, 1.0]
    hz = wall_height / 2.0
    for i, ob in enumerate(obstacles):
        name = f"{WALL_PREFIX}{i}"
        t = ob["type"]
        if t == "circle":
            g = spec.worldbody.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                                        size=[float(ob["radius"]), hz, 0.0])
            g.pos = [*map(float, ob["center"]), hz]
        elif t in ("box", "segment"):
            if t == "box":
                (cx, cy), (w, h) = ob["center"], ob["size"]
                yaw = float(ob.get("yaw", 0.0))
            else:
                a, b = np.asarray(ob["a"], float), np.asarray(ob["b"], float)
                cx, cy = (a + b) / 2.0
                w, h = float(np.linalg.norm(b - a)), SEGMENT_THICKNESS
                yaw = math.atan2(b[1] - a[1], b[0] - a[0])
            g = spec.worldbody.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX,
                                        size=[w / 2.0, h / 2.0, hz])
            g.pos = [float(cx), float(cy), hz]
            g.quat = [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]
        elif t == "polygon":
            v = np.asarray(ob["vertices"], float)
            verts = np.concatenate([np.c_[v, np.zeros(len(v))], np.c_[v, np.full(len(v),
                                                                               wall_height)]])
            mesh = spec.add_mesh(name=f"{name}_mesh")
            mesh.uservert = verts.ravel().tolist()
            g = spec.worldbody.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH,
                                        meshname=f"{name}_mesh")
        else:  # validated scenarios never get here
            raise ValueError(f"obstacles[{i}]: unknown type {t!r}")
        g.rgba = rgba
    return configure_model(spec.compile(), pd)  # type: ignore[arg-type]


def wall_geoms(model) -> np.ndarray:
    """Boolean mask over geoms: True for the walls added by :func:`build_model`."""
    import mujoco

    mask = np.zeros(model.ngeom, dtype=bool)
    for g in range(model.ngeom):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        mask[g] = name.startswith(WALL_PREFIX)
    return mask


def wall_contacts(model, data, walls: np.ndarray) -> int:
    """Number of active contacts between a robot geom (any geom of a non-world body) and a wall.

    Read from ``data.contact`` after a step, i.e. the contacts of the last physics step.
    """
    n = data.ncon
    if n == 0:
        return 0
    g1 = data.contact.geom1[:n]
    g2 = data.contact.geom2[:n]
    robot = model.geom_bodyid > 0
    hit = (walls[g1] & robot[g2]) | (walls[g2] & robot[g1])
    return int(np.count_nonzero(hit))


# --- the measured footprint -------------------------------------------------------------------


def _geom_points(model, data) -> np.ndarray:
    """World xy of points covering every collision geom of the robot (meshes: their vertices)."""
    import mujoco

    pts = []
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == 0 or (model.geom_contype[g] == 0
                                         and model.geom_conaffinity[g] == 0):
            continue  # the floor and walls, and visual-only geoms
        R = data.geom_xmat[g].reshape(3, 3)
        p = data.geom_xpos[g]
        t = model.geom_type[g]
        if t == mujoco.mjtGeom.mjGEOM_MESH:
            m = model.geom_dataid[g]
            a, n = model.mesh_vertadr[m], model.mesh_vertnum[m]
            local = model.mesh_vert[a:a + n]
        else:
            # Corners of the primitive's bounding box: a conservative cover of spheres,
            # capsules, cylinders and boxes alike.
            s = model.geom_size[g]
            if t == mujoco.mjtGeom.mjGEOM_SPHERE:
                e = np.array([s[0], s[0], s[0]])
            elif t in (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER):
                e = np.array([s[0], s[0], s[1] + (s[0] if t == mujoco.mjtGeom.mjGEOM_CAPSULE
                                                  else 0.0)])
            else:
                e = s[:3]
            local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1)
                              for sz in (-1, 1)]) * e
        pts.append(local @ R.T + p)
    return np.concatenate(pts)[:, :2]


def _cover(points: np.ndarray, k: int) -> tuple[np.ndarray, float]:
    """k equal circles with centres on the x axis covering ``points``; a small grid search."""
    # With centres on the x axis, within one 1 cm column only the point of largest |y| can be
    # the farthest from every centre: keep those (a few dozen points instead of millions).
    col = np.floor(points[:, 0] / 0.01).astype(np.int64)
    order = np.lexsort((-np.abs(points[:, 1]), col))
    first = np.r_[True, col[order][1:] != col[order][:-1]]
    points = points[order][first]
    xmin, xmax = float(points[:, 0].min()), float(points[:, 0].max())
    best: tuple[float, np.ndarray] = (math.inf, np.zeros((k, 2)))
    grid = np.linspace(xmin, xmax, 41)
    for a in grid:
        for b in grid[grid >= a]:
            c = np.c_[np.linspace(a, b, k), np.zeros(k)]
            r = float(np.max(np.min(np.linalg.norm(points[:, None] - c[None], axis=2), axis=1)))
            if r < best[0]:
                best = (r, c)
    return best[1], best[0]


def _extremes(points: np.ndarray) -> np.ndarray:
    """The points that matter to a cover with centres on the x axis: per 1 mm column of x the
    one of largest |y|, and the two x extremes (a few hundred of millions)."""
    col = np.floor(points[:, 0] / 0.001).astype(np.int64)
    order = np.lexsort((-np.abs(points[:, 1]), col))
    first = np.r_[True, col[order][1:] != col[order][:-1]]
    ends = points[[int(points[:, 0].argmin()), int(points[:, 0].argmax())]]
    out: np.ndarray = np.concatenate([points[order][first], ends])
    return out


def _round_up(r: float) -> float:
    """``r`` rounded up to the millimetre (a cover must not shrink by rounding)."""
    return math.ceil(r * 1000.0 - 1e-9) / 1000.0


def _cover_fitted(points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """k circles with centres on the x axis and radii fitted, covering ``points``.

    The centres are equally spaced from ``a`` to ``b``; each point is assigned to the centre
    nearest in x (a partition of the body into k slices), and each radius is the largest
    distance of its slice's points to its centre, so every point lies in its own circle (a
    cover by construction). (a, b) is chosen on a 41 x 41 grid over the extent to minimise
    the largest radius (the half width: what decides a corridor; to 0.1 mm), ties broken by
    how far the circles reach beyond the body's front and back (what decides a turn near a
    wall). End circles come out smaller than middle ones: the body tapers.
    """
    col = np.floor(points[:, 0] / 0.005).astype(np.int64)
    order = np.lexsort((-np.abs(points[:, 1]), col))
    first = np.r_[True, col[order][1:] != col[order][:-1]]
    # per 5 mm column only the point of largest |y| and the column's x extremes matter
    far = points[order][first]
    xmin, xmax = float(points[:, 0].min()), float(points[:, 0].max())
    pts = np.concatenate([far, points[[points[:, 0].argmin(), points[:, 0].argmax()]]])
    best: tuple[float, float, np.ndarray, np.ndarray] = (math.inf, math.inf, np.zeros(k),
                                                        np.zeros(k))
    grid = np.linspace(xmin, xmax, 41)
    for a in grid:
        for b in grid[grid > a]:
            cx = np.linspace(a, b, k)
            near = np.argmin(np.abs(pts[:, 0:1] - cx[None]), axis=1)
            d = np.hypot(pts[:, 0] - cx[near], pts[:, 1])
            r = np.zeros(k)
            np.maximum.at(r, near, d)
            over = max(0.0, float(np.max(cx + r)) - xmax) + max(0.0, xmin - float(np.min(cx - r)))
            key = (round(float(r.max()), 4), over)
            if key < best[:2]:
                best = (*key, cx, r)
    # the search ran on one point per column; the radii of the chosen centres are recomputed
    # on every point (in chunks), so the result is an exact cover of all of them
    cx = best[2]
    r = np.zeros(k)
    for lo in range(0, len(points), 1_000_000):
        chunk = points[lo:lo + 1_000_000]
        near = np.argmin(np.abs(chunk[:, 0:1] - cx[None]), axis=1)
        np.maximum.at(r, near, np.hypot(chunk[:, 0] - cx[near], chunk[:, 1]))
    return cx, r


def _walk(assets_dir: str | os.PathLike[str] | None, walk_s: float, vx: float,
          settle_s: float, command: tuple[float, float, float] | None = None
          ) -> tuple[np.ndarray, np.ndarray]:
    """A walk at ``vx`` straight ahead (or at body-frame ``command`` [vx, vy, wz]): the robot's
    geom points in the pelvis heading frame over the steady gait (after the first second), and
    the pelvis (x, y, yaw) at every tick."""
    sim = G1BatchSim(1, assets_dir)
    sim.reset(0)
    stand = np.zeros((1, 3))
    for _ in range(round(settle_s / C.POLICY_DT)):
        sim.step(stand)
    cmd = np.array([[vx, 0.0, 0.0]] if command is None else [list(command)], dtype=np.float64)
    local, pelvis = [], []
    m, d = sim.model, sim.datas[0]
    for tick in range(round(walk_s / C.POLICY_DT)):
        sim.step(cmd)
        r = sim.readout()
        pelvis.append((r.px[0], r.py[0], r.yaw[0]))
        if tick * C.POLICY_DT < 1.0:
            continue  # the first second accelerates; measure the steady gait
        c, s = math.cos(r.yaw[0]), math.sin(r.yaw[0])
        p = _geom_points(m, d) - np.array([r.px[0], r.py[0]])
        local.append(p @ np.array([[c, -s], [s, c]]))
    return np.concatenate(local), np.asarray(pelvis)


def _sway(pelvis: np.ndarray) -> tuple[float, float]:
    """(forward, lateral) sway: the pelvis' largest deviation from its own path averaged over
    one gait period, in the heading frame (the MPC plans the smoothed path; the real body
    swings about it)."""
    pv = pelvis[round(1.0 / C.POLICY_DT):]
    win = round(C.PHASE_PERIOD / C.POLICY_DT)
    kern = np.ones(win) / win
    sx = np.convolve(pv[:, 0], kern, "valid")
    sy = np.convolve(pv[:, 1], kern, "valid")
    off = win // 2
    dx = pv[off:off + len(sx), 0] - sx
    dy = pv[off:off + len(sy), 1] - sy
    yaw = pv[off:off + len(sx), 2]
    lat = np.abs(-np.sin(yaw) * dx + np.cos(yaw) * dy).max()
    lon = np.abs(np.cos(yaw) * dx + np.sin(yaw) * dy).max()
    return float(lon), float(lat)


def measure_footprint(
    assets_dir: str | os.PathLike[str] | None = None,
    k: int = 3,
    walk_s: float = 4.0,
    vx: float = 0.5,
    settle_s: float = 1.0,
    fitted: bool = False,
    with_sway: bool = True,
    gaits: tuple[tuple[float, float, float], ...] | None = None,
) -> dict[str, Any]:
    """Circles covering the G1's planar extent while walking (see the module docstring).

    ``fitted``: radii fitted per circle (:func:`_cover_fitted`, rounded up to the mm) instead
    of k equal circles (:func:`_cover`). ``with_sway=False``: the radii are the geometric
    cover alone (the body about the pelvis it is measured from), and the pelvis' sway about
    its smoothed path, still returned in ``sway``, is left to the MPC's safety margin, which
    must then exceed it (``g1_measured`` is measured so; see docs/navigation.md).

    ``gaits``: body-frame commands [vx, vy, wz] to walk ``walk_s`` each instead of the straight
    walk at ``vx``; the cover is of the union of their points (turns and lateral steps reach
    further than the straight walk), the sway the largest of the straight ones (wz = 0).

    Returns ``{"circles": [(dx, dy, r), ...], "sway": (sx, sy), "extent": [xmin, xmax, ymin,
    ymax]}`` with the circles in the pelvis heading frame (x forward), radius = cover + sway.
    """
    if gaits is None:
        pts, pelvis = _walk(assets_dir, walk_s, vx, settle_s)
        lon, lat = _sway(pelvis)
    else:
        parts, lon, lat = [], 0.0, 0.0
        for g in gaits:
            p, pelvis = _walk(assets_dir, walk_s, vx, settle_s, command=g)
            parts.append(_extremes(p))
            if g[2] == 0.0:
                s_lon, s_lat = _sway(pelvis)
                lon, lat = max(lon, s_lon), max(lat, s_lat)
        pts = np.concatenate(parts)
    sway = max(lat, lon) if with_sway else 0.0
    if fitted:
        cx, radii = _cover_fitted(pts, k)
        circles = [(round(float(x), 3), 0.0, _round_up(float(r) + sway))
                   for x, r in zip(cx, radii, strict=True)]
        radius = float(radii.max())
    else:
        centres, radius = _cover(pts, k)
        circles = [(round(float(x), 3), 0.0, round(radius + sway, 3)) for x, _ in centres]
    return {
        "circles": circles,
        "sway": (round(lon, 4), round(lat, 4)),
        "extent": [round(float(v), 3) for v in (pts[:, 0].min(), pts[:, 0].max(),
                                                pts[:, 1].min(), pts[:, 1].max())],
        "cover_radius": round(radius, 4),
    }
