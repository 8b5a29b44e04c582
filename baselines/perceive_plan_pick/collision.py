"""Collision model for planning: the arm as spheres, the scene as a Euclidean distance field.

Why this design (and not PyBullet ``getClosestPoints`` in a DIRECT client): the perceived scene
is a cloud of thousands of points; as boxes in PyBullet, one validity query of the whole arm
costs hundreds of microseconds and grows with the cloud. Here the cloud is voxelised once into
an occupancy grid whose Euclidean distance transform (EDT, a voxblox-style ESDF) turns every
query into a table look-up: one forward-kinematics pass places about 100 spheres that
conservatively cover the arm's URDF collision geometry, and a state is valid when each sphere
keeps ``radius + margin`` from the nearest occupied voxel, from analytic obstacles (fitted
berry spheres, the floor) and from the arm's own column and upper links. One query takes tens
of microseconds, independent of the cloud size. A test replays planned paths densely in
PyBullet against the true geometry to check that the approximation is conservative.
Where millimetres matter (the final approach), :class:`PointObstacles` gives exact distances
through a k-d tree, and :class:`CascadeChecker` asks the exact model only where the fast one
is in doubt. The forward kinematics of the sphere centres is a closed-form pass over the
URDF's joint chain (all rotations about z), checked against Pinocchio in the tests.

The sphere covering is derived from the URDF itself (Pinocchio's collision geometry model):
every box and cylinder is cut into cells and each cell is covered by its circumscribed sphere.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot.model import DEFAULT_SPEC, FINGER_JOINT_NAMES, JOINT_DIM, URDF_PATH, ScaraSpec
from robot.validate import check_fields

log = logging.getLogger(__name__)

# Links grouped by rigid body of the SCARA chain. Self-collision is checked exactly against the
# URDF's own shapes of the column (base frame) and link 1 (J1 frame), for the spheres of the
# bodies that can reach them (the hand and the quill). The hand is not checked against link 2: the quill runs through
# link 2, and in the URDF the palm overlaps link 2's box whenever J3 is high, which the real
# (and simulated) arm allows.
_GROUP_OF_JOINT = {"universe": "base", "j1": "link1", "j2": "link2", "j3": "quill", "j4": "hand",
                   "finger_left_joint": "hand", "finger_right_joint": "hand"}
_NEAR_COLUMN = ("hand", "quill")  # link 2 rides above the column's top (checked in a test)
_NEAR_LINK1 = ("hand", "quill")


@dataclass(frozen=True)
class CollisionConfig:
    """Parameters of the collision model.

    ``margin``: clearance (m) required beyond every sphere's radius (a negative value
    tolerates that much penetration, e.g. brushing fruit that hangs on compliant stems). ``voxel_size``: edge of
    the occupancy voxels (m). ``cell``: target half-size (m) of the cells that the sphere
    covering cuts boxes into (clamped per shape; smaller means tighter and more spheres).
    ``floor_z``: height of the table plane (m) below which nothing may go.
    """

    margin: float = 0.004
    voxel_size: float = 0.005
    cell_min: float = 0.005
    cell_max: float = 0.025
    hand_cell_min: float = 0.004  # the hand works close to fruit: a tighter covering (the final
    hand_cell_max: float = 0.012  # approach check uses a finer one still, e.g. 0.003 / 0.008)
    floor_z: float = 0.0
    self_collision: bool = True

    def __post_init__(self) -> None:
        check_fields(self)
        if not -0.02 <= self.margin <= 0.05:  # negative: tolerated penetration (compliant fruit)
            raise ValueError(f"margin must lie in [-0.02, 0.05] m, got {self.margin}")
        if self.voxel_size <= 0:
            raise ValueError(f"voxel_size must be positive, got {self.voxel_size}")
        if not (0 < self.cell_min <= self.cell_max and 0 < self.hand_cell_min <= self.hand_cell_max):
            raise ValueError("need 0 < cell_min <= cell_max and 0 < hand_cell_min <= hand_cell_max")


def _box_spheres(half: np.ndarray, cell_min: float, cell_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Centres (local) and radii of spheres covering a box of half extents ``half``."""
    c = float(np.clip(half.min(), cell_min, cell_max))
    n = np.maximum(1, np.ceil(half / c - 1e-9)).astype(int)
    cell_half = half / n
    axes = [(-half[i] + cell_half[i] * (2 * np.arange(n[i]) + 1)) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return grid, np.full(len(grid), float(np.linalg.norm(cell_half)))


def _cylinder_spheres(radius: float, half_length: float, cell_min: float) -> tuple[np.ndarray, np.ndarray]:
    """Spheres along the z axis covering a cylinder: radius sqrt(R^2 + a^2) for half-spacing a."""
    a = max(cell_min, 0.6 * radius)
    n = max(1, math.ceil(half_length / a - 1e-9))
    a = half_length / n
    z = -half_length + a * (2 * np.arange(n) + 1)
    centres = np.column_stack([np.zeros(n), np.zeros(n), z])
    return centres, np.full(n, math.hypot(radius, a))


class ArmSpheres:
    """A sphere covering of the arm's URDF collision geometry, placed by Pinocchio FK."""

    def __init__(self, spec: ScaraSpec = DEFAULT_SPEC, urdf_path: Path | str = URDF_PATH,
                 config: CollisionConfig = CollisionConfig()) -> None:
        import pinocchio as pin  # deferred: heavy import

        self._pin = pin
        self.spec = spec
        self.model = pin.buildModelFromUrdf(str(urdf_path))
        self.data = self.model.createData()
        geom = pin.buildGeomFromUrdf(self.model, str(urdf_path), pin.GeometryType.COLLISION)
        self._finger_idx = [self.model.idx_qs[self.model.getJointId(n)] for n in FINGER_JOINT_NAMES]
        self._arm_idx = [self.model.idx_qs[self.model.getJointId(n)] for n in ("j1", "j2", "j3", "j4")]
        joints: list[int] = []
        local: list[np.ndarray] = []
        radii: list[np.ndarray] = []
        groups: list[str] = []
        self.static_cylinders: list[tuple[np.ndarray, float, float, float]] = []  # (xy, r, z_lo, z_hi)
        self.link1_boxes: list[tuple[np.ndarray, np.ndarray]] = []  # (centre, half extents) in J1's frame
        for obj in geom.geometryObjects:
            shape = obj.geometry
            placement = obj.placement
            jname = self.model.names[obj.parentJoint]
            group = _GROUP_OF_JOINT.get(jname)
            if group is None:
                raise ValueError(f"collision geometry {obj.name} hangs from unexpected joint {jname}")
            kind = type(shape).__name__
            cmin, cmax = ((config.hand_cell_min, config.hand_cell_max) if group == "hand"
                          else (config.cell_min, config.cell_max))
            if kind == "Box":
                if group == "link1":
                    if not np.allclose(placement.rotation, np.eye(3)):
                        raise ValueError(f"{obj.name}: rotated link-1 boxes are not supported")
                    self.link1_boxes.append((np.asarray(placement.translation).copy(),
                                             np.asarray(shape.halfSide, dtype=float).copy()))
                c, r = _box_spheres(np.asarray(shape.halfSide, dtype=float), cmin, cmax)
            elif kind == "Cylinder":
                if group == "base":  # the static column: keep it analytic (exact and cheap)
                    t = np.asarray(placement.translation)
                    self.static_cylinders.append((t[:2].copy(), float(shape.radius),
                                                  t[2] - shape.halfLength, t[2] + shape.halfLength))
                    continue
                c, r = _cylinder_spheres(float(shape.radius), float(shape.halfLength), cmin)
            else:
                raise ValueError(f"collision geometry {obj.name}: unsupported shape {kind}")
            R = np.asarray(placement.rotation)
            t = np.asarray(placement.translation)
            local.append(c @ R.T + t)
            radii.append(r)
            joints.extend([obj.parentJoint] * len(r))
            groups.extend([group] * len(r))
        self.local = np.concatenate(local)
        self.radii = np.concatenate(radii)
        self.joint_of_sphere = np.asarray(joints)
        self.groups = np.asarray(groups)
        self._joint_ids = np.unique(self.joint_of_sphere)
        self.moving = self.groups != "base"
        self._joint_list = [int(j) for j in self._joint_ids]
        self._joint_pos = np.searchsorted(self._joint_ids, self.joint_of_sphere)
        self._local_h = np.column_stack([self.local, np.ones(len(self.local))])
        self._pick_rows = 3 * self._joint_pos[:, None] + np.arange(3)[None, :]
        self._pick_cols = np.repeat(np.arange(len(self.local))[:, None], 3, axis=1)
        self.j1_id = int(self.model.getJointId("j1"))
        self.j4_id = int(self.model.getJointId("j4"))
        self._chain = self._build_chain()
        self._H = np.zeros((3 * len(self._joint_list), 4))
        self._finger_travel = float(spec.finger_travel)
        log.debug("arm covered by %d spheres (radius %.4f..%.4f m)", len(self.radii),
                  self.radii.min(), self.radii.max())

    def __len__(self) -> int:
        return len(self.radii)

    def full_q(self, q: np.ndarray, gripper: float) -> np.ndarray:
        """The full URDF configuration (arm joints plus both finger joints)."""
        qq = np.zeros(self.model.nq)
        qq[self._arm_idx] = q
        qq[self._finger_idx] = min(max(0.5 * float(gripper), 0.0), self._finger_travel)
        return qq

    def _build_chain(self) -> list[tuple[int, int, tuple[float, float, float], str, tuple[float, float, float], int]] | None:
        """The kinematic chain as plain floats for the fast SCARA forward kinematics.

        Valid when every joint placement is unrotated and every joint is a revolute joint about
        z or a prismatic joint (any axis); otherwise ``None`` and Pinocchio is used.
        """
        chain = []
        for i in range(1, self.model.njoints):
            P = self.model.jointPlacements[i]
            if not np.allclose(P.rotation, np.eye(3)):
                return None
            jm = self.model.joints[i]
            kind = jm.shortname()
            if kind == "JointModelRZ":
                axis = (0.0, 0.0, 1.0)
                typ = "R"
            elif kind in ("JointModelPX", "JointModelPY", "JointModelPZ"):
                axis = tuple(float(v) for v in np.eye(3)["XYZ".index(kind[-1])])
                typ = "P"
            elif kind == "JointModelPrismaticUnaligned":
                axis = tuple(float(v) for v in jm.extract().axis)
                typ = "P"
            else:
                return None
            t = tuple(float(v) for v in P.translation)
            chain.append((i, int(self.model.parents[i]), t, typ, axis, int(self.model.idx_qs[i])))
        return chain

    def _frames_fast(self, qq: np.ndarray) -> np.ndarray:
        """(3J, 4) stacked top rows of the homogeneous poses of the sphere-carrying joints."""
        cos, sin = math.cos, math.sin
        phi = {0: 0.0}
        pos = {0: (0.0, 0.0, 0.0)}
        for i, parent, t, typ, axis, qi in self._chain:
            fp = phi[parent]
            px, py, pz = pos[parent]
            c, s = cos(fp), sin(fp)
            x = px + c * t[0] - s * t[1]
            y = py + s * t[0] + c * t[1]
            z = pz + t[2]
            v = float(qq[qi])
            if typ == "R":
                phi[i] = fp + v
            else:
                phi[i] = fp
                x += v * (c * axis[0] - s * axis[1])
                y += v * (s * axis[0] + c * axis[1])
                z += v * axis[2]
            pos[i] = (x, y, z)
        rows = []
        for j in self._joint_list:
            f = phi[j]
            c, s = cos(f), sin(f)
            x, y, z = pos[j]
            rows += [[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, z]]
        return np.array(rows)

    def centres(self, q: np.ndarray, gripper: float) -> np.ndarray:
        """World (base-frame) centres of all spheres at arm joints ``q`` and opening ``gripper``."""
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (JOINT_DIM,):
            raise ValueError(f"q must have shape ({JOINT_DIM},), got {q.shape}")
        qq = self.full_q(q, gripper)
        if self._chain is not None:
            H = self._frames_fast(qq)
        else:
            self._pin.forwardKinematics(self.model, self.data, qq)
            oMi = self.data.oMi
            H = np.concatenate([oMi[j].homogeneous[:3] for j in self._joint_list])
        self._H = H
        return (H @ self._local_h.T)[self._pick_rows, self._pick_cols]

    def centres_pinocchio(self, q: np.ndarray, gripper: float) -> np.ndarray:
        """Reference implementation of :meth:`centres` with Pinocchio (for tests)."""
        self._pin.forwardKinematics(self.model, self.data, self.full_q(np.asarray(q, float), gripper))
        H = np.concatenate([self.data.oMi[j].homogeneous[:3] for j in self._joint_list])
        return (H @ self._local_h.T)[self._pick_rows, self._pick_cols]

    def joint_frame_rows(self, joint_id: int) -> np.ndarray:
        """Top 3x4 rows of a sphere-carrying joint's pose after the last :meth:`centres` call."""
        k = self._joint_list.index(joint_id)
        return self._H[3 * k:3 * k + 3]

    def centres_batch(self, Q: np.ndarray, gripper: float) -> tuple[np.ndarray, dict[int, tuple[np.ndarray, np.ndarray]]]:
        """Sphere centres for a batch of arm configurations ``Q`` (B, 4) -> (B, N, 3).

        Also returns, per joint id, its yaw (B,) and origin (B, 3): every frame of this chain is
        a rotation about z. Falls back to a loop over :meth:`centres` if the fast chain does not apply.
        """
        Q = np.asarray(Q, dtype=np.float64).reshape(-1, JOINT_DIM)
        B = len(Q)
        if self._chain is None:
            out = np.stack([self.centres(q, gripper) for q in Q])
            frames = {}
            for j in (self.j1_id, self.j4_id):
                rows = []
                for q in Q:
                    self.centres(q, gripper)
                    rows.append(self.joint_frame_rows(j).copy())
                R = np.stack(rows)
                frames[j] = (np.arctan2(R[:, 1, 0], R[:, 0, 0]), R[:, :, 3])
            return out, frames
        finger = min(max(0.5 * float(gripper), 0.0), self._finger_travel)
        qq = np.zeros((B, self.model.nq))
        qq[:, self._arm_idx] = Q
        qq[:, self._finger_idx] = finger
        phi = {0: np.zeros(B)}
        pos = {0: np.zeros((B, 3))}
        for i, parent, t, typ, axis, qi in self._chain:
            fp = phi[parent]
            c, s = np.cos(fp), np.sin(fp)
            p = pos[parent].copy()
            p[:, 0] += c * t[0] - s * t[1]
            p[:, 1] += s * t[0] + c * t[1]
            p[:, 2] += t[2]
            v = qq[:, qi]
            if typ == "R":
                phi[i] = fp + v
            else:
                phi[i] = fp
                p[:, 0] += v * (c * axis[0] - s * axis[1])
                p[:, 1] += v * (s * axis[0] + c * axis[1])
                p[:, 2] += v * axis[2]
            pos[i] = p
        ang = np.stack([phi[j] for j in self._joint_list], axis=1)[:, self._joint_pos]  # (B, N)
        org = np.stack([pos[j] for j in self._joint_list], axis=1)[:, self._joint_pos]  # (B, N, 3)
        C, S = np.cos(ang), np.sin(ang)
        lx, ly, lz = self.local[:, 0], self.local[:, 1], self.local[:, 2]
        out = np.empty((B, len(self.local), 3))
        out[..., 0] = C * lx - S * ly + org[..., 0]
        out[..., 1] = S * lx + C * ly + org[..., 1]
        out[..., 2] = lz + org[..., 2]
        frames = {j: (phi[j], pos[j]) for j in (self.j1_id, self.j4_id)}
        return out, frames


class VoxelObstacles:
    """An occupancy grid of perceived points with its Euclidean distance transform.

    The obstacle model is the set of occupied voxel centres. ``distance(p)`` is the EDT value
    at the voxel holding ``p`` less half a voxel diagonal, a lower bound of the distance
    from ``p`` to every occupied voxel centre (so the distance to the points themselves is
    under-stated by at most half a diagonal more; the checker's margin absorbs that). Points
    outside the grid are clipped onto it, which keeps the bound (the grid box is convex and
    holds every voxel centre).
    """

    def __init__(self, points: np.ndarray, voxel_size: float = 0.005, padding: float = 0.08) -> None:
        from scipy import ndimage

        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if voxel_size <= 0:
            raise ValueError(f"voxel_size must be positive, got {voxel_size}")
        self.voxel_size = float(voxel_size)
        self.n_points = len(pts)
        if len(pts) == 0:
            self.origin = np.zeros(3)
            self.shape = (0, 0, 0)
            self.dist = np.zeros((0, 0, 0), dtype=np.float32)
            return
        lo = pts.min(axis=0) - padding
        hi = pts.max(axis=0) + padding
        self.origin = lo
        shape = np.ceil((hi - lo) / voxel_size).astype(int) + 1
        self.shape = tuple(int(s) for s in shape)
        occ = np.zeros(self.shape, dtype=bool)
        idx = np.floor((pts - lo) / voxel_size).astype(int)
        occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
        edt = ndimage.distance_transform_edt(~occ, sampling=voxel_size)
        self.dist = (edt - 0.5 * math.sqrt(3.0) * voxel_size).astype(np.float32)

    def distance(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        out = np.full(len(p), np.inf)
        if self.n_points == 0:
            return out
        idx = np.floor((p - self.origin) / self.voxel_size).astype(int)
        i = np.minimum(np.maximum(idx, 0), np.asarray(self.shape) - 1)
        out[:] = self.dist[i[:, 0], i[:, 1], i[:, 2]]
        return out


class PointObstacles:
    """Exact distances to a point cloud through a k-d tree (for short, close-range checks).

    Slower to query than :class:`VoxelObstacles` for long planning runs but without its
    voxel bound: used for the final approach, where millimetres matter.
    """

    def __init__(self, points: np.ndarray, max_distance: float = 0.03) -> None:
        from scipy.spatial import cKDTree

        self.max_distance = float(max_distance)  # farther distances are reported as +inf
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        self.n_points = len(pts)
        self._tree = cKDTree(pts) if len(pts) else None

    def distance(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        if self._tree is None:
            return np.full(len(p), np.inf)
        d, _ = self._tree.query(p, k=1, distance_upper_bound=self.max_distance)
        return np.asarray(d, dtype=np.float64)


@dataclass(frozen=True)
class SphereObstacle:
    """A solid sphere obstacle (e.g. a fitted neighbouring berry, including its unseen back)."""

    centre: tuple[float, float, float]
    radius: float

    def __post_init__(self) -> None:
        if self.radius <= 0 or not np.all(np.isfinite(self.centre)):
            raise ValueError(f"bad sphere obstacle {self}")


class CollisionChecker:
    """Validity of arm configurations against a scene, for a planner that knows no simulator.

    ``is_valid(q)`` uses the current gripper opening (``set_gripper``); ``segment_valid``
    checks a straight joint-space segment densely.
    """

    def __init__(self, arm: ArmSpheres, voxels: VoxelObstacles | PointObstacles | None = None,
                 spheres: tuple[SphereObstacle, ...] = (), config: CollisionConfig = CollisionConfig(),
                 gripper: float | None = None) -> None:
        self.arm = arm
        self.voxels = voxels if voxels is not None and voxels.n_points > 0 else None
        self.config = config
        self.gripper = arm.spec.gripper_max_opening if gripper is None else float(gripper)
        self._sph_c = np.array([s.centre for s in spheres], dtype=float).reshape(-1, 3)
        self._sph_r = np.array([s.radius for s in spheres], dtype=float)
        self.lower = arm.spec.joint_lower - 1e-9
        self.upper = arm.spec.joint_upper + 1e-9
        g = arm.groups
        self._near_column = np.flatnonzero(np.isin(g, _NEAR_COLUMN))
        self._near_link1 = np.flatnonzero(np.isin(g, _NEAR_LINK1))
        self._hand_reach = self._reach()
        self._fast_voxels = isinstance(self.voxels, VoxelObstacles)
        if self._fast_voxels:
            v = self.voxels
            self._flat = v.dist.ravel()
            self._strides = np.array([v.shape[1] * v.shape[2], v.shape[2], 1])
            self._vmax = np.asarray(v.shape) - 1
        self.n_checks = 0

    def _reach(self) -> float:
        """Largest horizontal distance from the wrist axis to the surface of a hand or quill sphere."""
        arm = self.arm
        reach = 0.0
        for q4 in (0.0, 1.0, 2.0):
            c = arm.centres(np.array([0.0, 0.0, 0.1, q4]), arm.spec.gripper_max_opening)
            w = arm.joint_frame_rows(arm.j4_id)[:, 3]
            m = np.isin(arm.groups, ("hand", "quill"))
            reach = max(reach, float(np.max(np.hypot(c[m, 0] - w[0], c[m, 1] - w[1]) + arm.radii[m])))
        return reach

    def set_gripper(self, opening: float) -> None:
        self.gripper = float(opening)

    def _voxel_distance(self, c: np.ndarray) -> np.ndarray:
        # Clipping onto the grid is safe: the grid box holds every point and is convex, so the
        # clipped query is no farther from any point than the query itself.
        v = self.voxels
        if not self._fast_voxels:
            return v.distance(c)
        idx = np.floor((c - v.origin) * (1.0 / v.voxel_size)).astype(np.int64)
        idx = np.minimum(np.maximum(idx, 0), self._vmax)
        return self._flat[idx @ self._strides]

    def _self_gap(self, c: np.ndarray) -> float:
        """Exact gap from the hand, quill and link 2 spheres to the column and link 1 shapes."""
        arm = self.arm
        r = arm.radii
        gap = math.inf
        wrist = arm.joint_frame_rows(arm.j4_id)[:, 3]
        w_radial = math.hypot(wrist[0], wrist[1])
        m = self._near_column
        for xy, rad, z_lo, z_hi in arm.static_cylinders:
            if w_radial - self._hand_reach - rad > 0.02:  # hand far from the column: nothing to check
                continue
            cm, rm = c[m], r[m]
            radial = np.sqrt(((cm[:, :2] - xy) ** 2).sum(axis=1)) - rad
            out_z = np.maximum(np.maximum(z_lo - cm[:, 2], cm[:, 2] - z_hi), 0.0)
            dist = np.sqrt(np.maximum(radial, 0.0) ** 2 + out_z ** 2) + np.minimum(np.maximum(radial, -out_z), 0.0)
            gap = min(gap, float((dist - rm).min()))
        if arm.link1_boxes:
            T = arm.joint_frame_rows(arm.j1_id)
            w_local = (wrist - T[:, 3]) @ T[:, :3]
            m = self._near_link1
            local = None
            for centre, half in arm.link1_boxes:
                d_xy = np.maximum(np.abs(w_local[:2] - centre[:2]) - half[:2], 0.0)
                if math.hypot(d_xy[0], d_xy[1]) > self._hand_reach + 0.05:
                    continue
                if local is None:
                    local = (c[m] - T[:, 3]) @ T[:, :3]
                d = np.abs(local - centre) - half
                dist = np.sqrt((np.maximum(d, 0.0) ** 2).sum(axis=1)) + np.minimum(d.max(axis=1), 0.0)
                gap = min(gap, float((dist - r[m]).min()))
        return gap

    def clearance(self, q: np.ndarray) -> float:
        """Smallest gap (m) between the arm's spheres and anything; negative = penetration.

        The margin is not subtracted; ``is_valid`` compares against it.
        """
        self.n_checks += 1
        c = self.arm.centres(q, self.gripper)
        r = self.arm.radii
        gaps = c[:, 2] - (r + self.config.floor_z)
        if self.voxels is not None:
            gaps = np.minimum(gaps, self._voxel_distance(c) - r)
        gap = float(gaps.min())
        if len(self._sph_r):
            d = np.sqrt(((c[:, None, :] - self._sph_c[None, :, :]) ** 2).sum(axis=2))
            gap = min(gap, float((d - r[:, None] - self._sph_r[None, :]).min()))
        if self.config.self_collision:
            gap = min(gap, self._self_gap(c))
        return gap

    def clearance_batch(self, Q: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`clearance` for configurations ``Q`` (B, 4) -> (B,)."""
        Q = np.asarray(Q, dtype=np.float64).reshape(-1, JOINT_DIM)
        self.n_checks += len(Q)
        c, frames = self.arm.centres_batch(Q, self.gripper)
        r = self.arm.radii
        gaps = c[..., 2] - (r + self.config.floor_z)
        if self.voxels is not None:
            gaps = np.minimum(gaps, self._voxel_distance(c.reshape(-1, 3)).reshape(gaps.shape) - r)
        gap = gaps.min(axis=1)
        if len(self._sph_r):
            d = np.sqrt(((c[:, :, None, :] - self._sph_c[None, None, :, :]) ** 2).sum(axis=3))
            gap = np.minimum(gap, (d - r[None, :, None] - self._sph_r[None, None, :]).min(axis=(1, 2)))
        if self.config.self_collision:
            m = self._near_column
            cm, rm = c[:, m], r[m]
            for xy, rad, z_lo, z_hi in self.arm.static_cylinders:
                radial = np.sqrt(((cm[..., :2] - xy) ** 2).sum(axis=2)) - rad
                out_z = np.maximum(np.maximum(z_lo - cm[..., 2], cm[..., 2] - z_hi), 0.0)
                dist = (np.sqrt(np.maximum(radial, 0.0) ** 2 + out_z ** 2)
                        + np.minimum(np.maximum(radial, -out_z), 0.0))
                gap = np.minimum(gap, (dist - rm).min(axis=1))
            if self.arm.link1_boxes:
                yaw1, p1 = frames[self.arm.j1_id]
                m = self._near_link1
                rel = c[:, m] - p1[:, None, :]
                cs, sn = np.cos(yaw1)[:, None], np.sin(yaw1)[:, None]
                local = np.stack([cs * rel[..., 0] + sn * rel[..., 1], -sn * rel[..., 0] + cs * rel[..., 1],
                                  rel[..., 2]], axis=2)
                for centre, half in self.arm.link1_boxes:
                    d = np.abs(local - centre) - half
                    dist = np.sqrt((np.maximum(d, 0.0) ** 2).sum(axis=2)) + np.minimum(d.max(axis=2), 0.0)
                    gap = np.minimum(gap, (dist - r[m]).min(axis=1))
        return gap

    def valid_batch(self, Q: np.ndarray) -> np.ndarray:
        """Validity (bool (B,)) of configurations ``Q`` (B, 4): within limits and clear by the margin."""
        Q = np.asarray(Q, dtype=np.float64).reshape(-1, JOINT_DIM)
        ok = np.all((Q >= self.lower) & (Q <= self.upper), axis=1)
        if not ok.any():
            return ok
        out = np.zeros(len(Q), dtype=bool)
        out[ok] = self.clearance_batch(Q[ok]) >= self.config.margin
        return out

    def is_valid(self, q: np.ndarray) -> bool:
        q = np.asarray(q, dtype=np.float64)
        if not ((q >= self.lower) & (q <= self.upper)).all():  # NaN fails both
            return False
        return self.clearance(q) >= self.config.margin

    def segment_valid(self, q0: np.ndarray, q1: np.ndarray, step: float = 0.01) -> bool:
        """Check a straight joint-space segment at joint steps of at most ``step`` (rad or m)."""
        q0 = np.asarray(q0, dtype=np.float64)
        q1 = np.asarray(q1, dtype=np.float64)
        n = max(1, math.ceil(float(np.max(np.abs(q1 - q0))) / step))
        Q = q0 + (q1 - q0) * (np.arange(n + 1) / n)[:, None]
        for k in range(0, n + 1, 64):  # chunks bound memory and stop early on a hit
            if not self.valid_batch(Q[k:k + 64]).all():
                return False
        return True

    def path_valid(self, path: np.ndarray, step: float = 0.01) -> bool:
        path = np.asarray(path, dtype=np.float64)
        return all(self.segment_valid(path[i], path[i + 1], step) for i in range(len(path) - 1))


class CascadeChecker:
    """Valid when any of its checkers says so, asking the cheap (coarse) one first.

    Each checker is conservative with respect to the true arm and scene, so a state one of
    them accepts is clear; the fine, exact checker is asked only where the coarse one is in
    doubt (next to fruit), which keeps planning fast without rejecting tight but free poses.
    """

    def __init__(self, *checkers: CollisionChecker) -> None:
        if not checkers:
            raise ValueError("CascadeChecker needs at least one checker")
        self.checkers = checkers

    def set_gripper(self, opening: float) -> None:
        for c in self.checkers:
            c.set_gripper(opening)

    def valid_batch(self, Q: np.ndarray) -> np.ndarray:
        Q = np.asarray(Q, dtype=np.float64).reshape(-1, JOINT_DIM)
        ok = self.checkers[0].valid_batch(Q)
        for c in self.checkers[1:]:
            if ok.all():
                break
            todo = np.flatnonzero(~ok)
            ok[todo] = c.valid_batch(Q[todo])
        return ok

    def is_valid(self, q: np.ndarray) -> bool:
        return any(c.is_valid(q) for c in self.checkers)

    def segment_valid(self, q0: np.ndarray, q1: np.ndarray, step: float = 0.01) -> bool:
        q0 = np.asarray(q0, dtype=np.float64)
        q1 = np.asarray(q1, dtype=np.float64)
        n = max(1, math.ceil(float(np.max(np.abs(q1 - q0))) / step))
        Q = q0 + (q1 - q0) * (np.arange(n + 1) / n)[:, None]
        for k in range(0, n + 1, 64):
            if not self.valid_batch(Q[k:k + 64]).all():
                return False
        return True

    def path_valid(self, path: np.ndarray, step: float = 0.01) -> bool:
        path = np.asarray(path, dtype=np.float64)
        return all(self.segment_valid(path[i], path[i + 1], step) for i in range(len(path) - 1))
