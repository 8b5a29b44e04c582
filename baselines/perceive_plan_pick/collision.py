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

Planning asks Python per batch, not per state: :meth:`CollisionChecker.sphere_gaps_batch`
evaluates every sphere's gap for many configurations in one vectorised pass, and
:func:`segments_valid` decides straight joint-space motions (many at once) with the answer of
the dense per-state check while evaluating only a few of their states: the intervals between
evaluated states are certified free from the gaps at their ends and a bound on how far each
sphere can move (:attr:`ArmSpheres.motion_bound`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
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


_SCREEN_CELLS = 3  # PointObstacles' screening grid: cells per max_distance
EXACT_BELOW = 0.05  # m: batched gaps are exact below this; larger ones may read as a bound above it


@dataclass(frozen=True)
class CollisionConfig:
    """Parameters of the collision model.

    ``margin``: clearance (m) required beyond every sphere's radius (a negative value
    tolerates that much penetration, e.g. brushing fruit that hangs on compliant stems). ``voxel_size``: edge of
    the occupancy voxels (m). ``cell``: target half-size (m) of the cells that the sphere
    covering cuts boxes into (clamped per shape; smaller means tighter and more spheres).
    ``floor_z``: height of the table plane (m) below which nothing may go.
    ``certified_segments``: segment checks evaluate a few states and certify the intervals
    between them (:func:`segments_valid`) rather than every state; the answer is the same.
    ``off_grid_bound``: a point off the voxel grid reads at least its distance to the box of
    the occupied voxels (:meth:`VoxelObstacles.raise_outside`), not just the boundary voxel's value.
    """

    margin: float = 0.004
    voxel_size: float = 0.005
    cell_min: float = 0.005
    cell_max: float = 0.025
    hand_cell_min: float = 0.004  # the hand works close to fruit: a tighter covering (the final
    hand_cell_max: float = 0.012  # approach check uses a finer one still, e.g. 0.003 / 0.008)
    floor_z: float = 0.0
    self_collision: bool = True
    certified_segments: bool = True  # False: check every state of a segment (the old, slower way; same answer)
    off_grid_bound: bool = True  # False: off-grid points read the boundary voxel only (the old model)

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
        self._local_xy = self.local[:, 0] + 1j * self.local[:, 1]
        self._pick_rows = 3 * self._joint_pos[:, None] + np.arange(3)[None, :]
        self._pick_cols = np.repeat(np.arange(len(self.local))[:, None], 3, axis=1)
        self.j1_id = int(self.model.getJointId("j1"))
        self.j4_id = int(self.model.getJointId("j4"))
        self._chain = self._build_chain()
        self._H = np.zeros((3 * len(self._joint_list), 4))
        self._finger_travel = float(spec.finger_travel)
        self.motion_bound = self._motion_bound()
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

    def _motion_bound(self) -> np.ndarray | None:
        """(N, 4): how far (m) each sphere centre can move per unit of each arm joint, anywhere.

        Along a straight joint-space motion ``dq`` a sphere's centre travels at most
        ``motion_bound @ |dq|``: a revolute joint moves it by its horizontal distance from that
        joint's axis per radian (bounded over all configurations by the triangle inequality
        along the chain, finger travel included), a prismatic joint by one metre per metre.
        ``None`` when the fast chain does not apply (then segments are checked densely).
        """
        if self._chain is None:
            return None
        links = {i: (parent, t, typ, axis, qi) for i, parent, t, typ, axis, qi in self._chain}
        arm_col = {qi: k for k, qi in enumerate(self._arm_idx)}
        out = np.zeros((len(self.local), JOINT_DIM))
        for s, (joint, loc) in enumerate(zip(self.joint_of_sphere, self.local)):
            rho = math.hypot(loc[0], loc[1])  # horizontal distance to the axis of the current frame
            k = int(joint)
            while k != 0:
                parent, t, typ, axis, qi = links[k]
                if typ == "R":
                    if qi in arm_col:
                        out[s, arm_col[qi]] = rho
                    rho += math.hypot(t[0], t[1])
                else:
                    if qi in arm_col:
                        out[s, arm_col[qi]] = math.sqrt(sum(a * a for a in axis))
                    travel = self._finger_travel if qi not in arm_col else 0.0
                    if qi in arm_col and math.hypot(axis[0], axis[1]) > 0:
                        return None  # a horizontal prismatic arm joint: not this SCARA
                    rho += math.hypot(t[0], t[1]) + travel * math.hypot(axis[0], axis[1])
                k = parent
        return out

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
        xy, z, fr = self.centres_split(Q, gripper)
        out = np.stack([xy.real, xy.imag, z], axis=2)
        frames = {j: (np.angle(e), np.stack([o.real, o.imag, oz], axis=1)) for j, (e, o, oz) in fr.items()}
        return out, frames

    def centres_split(self, Q: np.ndarray, gripper: float) -> tuple[np.ndarray, np.ndarray, dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]]:
        """:meth:`centres_batch` in the planner's inner-loop form (fast chain only).

        Horizontal positions as complex numbers ``x + iy`` (B, N) and heights (B, N); per joint
        id of J1 and J4 its heading ``exp(i yaw)`` (B,), origin ``x + iy`` (B,) and height (B,).
        Every rotation of the chain is about z, so a sphere's position is a sum over the chain's
        few distinct headings ``exp(i (sum of joint angles))`` of constant complex offsets
        (:meth:`_linear_form`), and its height is linear in the joints.
        """
        Q = np.asarray(Q, dtype=np.float64).reshape(-1, JOINT_DIM)
        angles, W, zc, zq, j1_col, j4_col = self._linear_form(float(gripper))
        H = []
        for a in angles:
            ang = None
            for k in a:  # explicit sums in a fixed order: the same bits whatever the batch
                ang = Q[:, k] if ang is None else ang + Q[:, k]
            H.append(np.ones(len(Q), dtype=np.complex128) if ang is None else np.exp(1j * ang))
        xy = H[0][:, None] * W[0]
        for h, w in zip(H[1:], W[1:]):
            xy = xy + h[:, None] * w
        z = np.broadcast_to(zc, xy.shape)
        for k, coef in zq:  # heights: linear in the prismatic joint(s)
            z = z + Q[:, k:k + 1] * coef
        n = len(self.local)
        frames = {}
        for jid, (col, hk) in ((self.j1_id, j1_col), (self.j4_id, j4_col)):
            frames[jid] = (H[hk], xy[:, n + col], z[:, n + col])
        return xy[:, :n], z[:, :n], frames

    def _linear_form(self, gripper: float) -> tuple:
        """The chain as constants: headings (arm columns summed), offsets per heading, heights.

        Columns: the N spheres, then the origins of J1 and J4. Cached per gripper opening.
        """
        key = round(min(max(0.5 * gripper, 0.0), self._finger_travel), 12)
        cache = self.__dict__.setdefault("_linear_cache", {})
        if key in cache:
            return cache[key]
        finger = key
        col = {qi: k for k, qi in enumerate(self._arm_idx)}
        # per joint: heading (tuple of arm columns summed), origin {heading: complex}, z (const, coef (4,))
        head = {0: ()}
        org: dict[int, dict[tuple[int, ...], complex]] = {0: {}}
        zc = {0: 0.0}
        zq = {0: np.zeros(JOINT_DIM)}
        for i, parent, t, typ, axis, qi in self._chain:
            h = head[parent]
            o = dict(org[parent])
            o[h] = o.get(h, 0j) + complex(t[0], t[1])
            c, cq = zc[parent] + t[2], zq[parent].copy()
            if typ == "R":
                if qi not in col:
                    raise ValueError("a revolute joint outside the arm")
                head[i] = tuple(sorted(h + (col[qi],)))
            else:
                head[i] = h
                if qi in col:
                    if abs(axis[0]) + abs(axis[1]) > 0:
                        raise ValueError("a horizontal prismatic arm joint")
                    cq[col[qi]] += axis[2]
                else:
                    o[h] = o[h] + finger * complex(axis[0], axis[1])
                    c += finger * axis[2]
            org[i], zc[i], zq[i] = o, c, cq
        joints = [int(j) for j in self.joint_of_sphere] + [self.j1_id, self.j4_id]
        local = list(self._local_xy) + [0j, 0j]
        lz = list(self.local[:, 2]) + [0.0, 0.0]
        angles = sorted({head[j] for j in joints} | {h for j in joints for h in org[j]})
        pos = {a: k for k, a in enumerate(angles)}
        W = np.zeros((len(angles), len(joints)), dtype=np.complex128)
        Zc = np.zeros(len(joints))
        Zq = np.zeros((JOINT_DIM, len(joints)))
        for s, (j, l, z) in enumerate(zip(joints, local, lz)):
            for h, v in org[j].items():
                W[pos[h], s] += v
            W[pos[head[j]], s] += l
            Zc[s] = zc[j] + z
            Zq[:, s] = zq[j]
        zterms = [(k, Zq[k]) for k in range(JOINT_DIM) if Zq[k].any()]
        out = (angles, list(W), Zc, zterms, (0, pos[head[self.j1_id]]), (1, pos[head[self.j4_id]]))
        cache[key] = out
        return out


class VoxelObstacles:
    """An occupancy grid of perceived points with its Euclidean distance transform.

    The obstacle model is the set of occupied voxel centres. ``distance(p)`` is the EDT value
    at the voxel holding ``p`` less half a voxel diagonal, a lower bound of the distance
    from ``p`` to every occupied voxel centre (so the distance to the points themselves is
    under-stated by at most half a diagonal more; the checker's margin absorbs that). Points
    outside the grid are clipped onto it, which keeps the bound (the grid box is convex and
    holds every voxel centre), and read at least their distance to the box of the occupied
    voxel centres (:meth:`raise_outside`).

    The transform is evaluated lazily: a voxel's value is computed the first time it is
    looked up, from its nearest occupied voxel (a k-d tree over the occupied voxels), exactly
    as the full transform would give it; once 1/32 of the grid has been asked for (where the
    tree has cost what the transform does), the rest is filled by one full transform
    (``scipy.ndimage.distance_transform_edt``). A pick
    whose transit is a straight move looks up a few thousand voxels, not the whole grid.
    """

    def __init__(self, points: np.ndarray, voxel_size: float = 0.005, padding: float = 0.08) -> None:
        from scipy.spatial import cKDTree

        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if voxel_size <= 0:
            raise ValueError(f"voxel_size must be positive, got {voxel_size}")
        self.voxel_size = float(voxel_size)
        self.n_points = len(pts)
        self._half_diag = 0.5 * math.sqrt(3.0) * self.voxel_size
        if len(pts) == 0:
            self.origin = np.zeros(3)
            self.shape = (0, 0, 0)
            self._flat = np.zeros(0, dtype=np.float32)
            return
        lo = pts.min(axis=0) - padding
        hi = pts.max(axis=0) + padding
        self.origin = lo
        shape = np.ceil((hi - lo) / voxel_size).astype(int) + 1
        self.shape = tuple(int(s) for s in shape)
        idx = np.floor((pts - lo) / voxel_size).astype(np.int64)
        self._occupied = np.unique(idx, axis=0)
        self._occ_lo = lo + (self._occupied.min(axis=0) + 0.5) * voxel_size  # box of the occupied centres
        self._occ_hi = lo + (self._occupied.max(axis=0) + 0.5) * voxel_size
        self._grid_hi = lo + shape * voxel_size  # the grid's far faces
        self._tree = cKDTree(self._occupied)
        self._flat = np.full(int(np.prod(shape)), np.nan, dtype=np.float32)
        self._n_lazy = 0
        self._complete = False

    @property
    def dist(self) -> np.ndarray:
        """The whole transform less half a voxel diagonal (float32, ``shape``)."""
        self._fill_all()
        return self._flat.reshape(self.shape)

    def _fill_all(self) -> None:
        if self._complete or self.n_points == 0:
            return
        from scipy import ndimage

        occ = np.zeros(self.shape, dtype=bool)
        occ[self._occupied[:, 0], self._occupied[:, 1], self._occupied[:, 2]] = True
        edt = ndimage.distance_transform_edt(~occ, sampling=self.voxel_size)
        self._flat = (edt - self._half_diag).astype(np.float32).ravel()
        self._complete = True

    def lookup_flat(self, flat: np.ndarray) -> np.ndarray:
        """Values (float32) at flat voxel indices, computing those not known yet."""
        vals = self._flat[flat]
        if self._complete:
            return vals
        miss = np.isnan(vals)
        if not miss.any():
            return vals
        new = np.unique(flat[miss])
        if self._n_lazy + len(new) > len(self._flat) // 32:  # past this, one full transform is cheaper
            self._fill_all()
            return self._flat[flat]
        ijk = np.stack(np.unravel_index(new, self.shape), axis=1)
        _, nearest = self._tree.query(ijk)
        delta = (ijk - self._occupied[nearest]) * self.voxel_size  # as the EDT: sampled index offsets
        self._flat[new] = (np.sqrt((delta * delta).sum(axis=1)) - self._half_diag).astype(np.float32)
        self._n_lazy += len(new)
        return self._flat[flat]

    def raise_outside(self, x: np.ndarray, y: np.ndarray, z: np.ndarray, vals: np.ndarray) -> np.ndarray:
        """Look-ups ``vals`` of points outside the grid, raised to their distance from the occupied box.

        A point off the grid reads the value of the boundary voxel it is clipped to (about
        the padding, whatever its true distance): a link sphere larger than the padding then
        looks in collision however far away it is. Every occupied voxel centre lies in the
        box ``occupied_lo..occupied_hi``, so the distance to that box is a lower bound too,
        and the larger of the two is kept (inside the grid nothing changes).
        """
        lo, hi = self.origin, self._grid_hi
        out = np.flatnonzero(((x < lo[0]) | (x > hi[0]) | (y < lo[1]) | (y > hi[1]) | (z < lo[2]) | (z > hi[2])).ravel())
        if not len(out):
            return vals
        vals = np.array(vals, dtype=np.float64)
        flat = vals.reshape(-1)
        a, b = self._occ_lo, self._occ_hi
        d2 = 0.0
        for coord, k in ((x, 0), (y, 1), (z, 2)):
            c = coord.reshape(-1)[out]
            e = np.maximum(np.maximum(a[k] - c, c - b[k]), 0.0)
            d2 = d2 + e * e
        flat[out] = np.maximum(flat[out], np.sqrt(d2))
        return vals

    def distance(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        out = np.full(len(p), np.inf)
        if self.n_points == 0:
            return out
        idx = np.floor((p - self.origin) / self.voxel_size).astype(int)
        i = np.minimum(np.maximum(idx, 0), np.asarray(self.shape) - 1)
        vals = self.lookup_flat(np.ravel_multi_index((i[:, 0], i[:, 1], i[:, 2]), self.shape))
        out[:] = self.raise_outside(p[:, 0], p[:, 1], p[:, 2], vals)
        return out


class PointObstacles:
    """Exact distances to a point cloud through a k-d tree (for short, close-range checks).

    Slower to query than :class:`VoxelObstacles` for long planning runs but without its
    voxel bound: used for the final approach, where millimetres matter. Queries are first
    screened by a grid of cells (a third of ``max_distance``) marking every cell that comes
    closer than ``max_distance`` to a cell holding a point: a query in an unmarked cell is
    farther than ``max_distance`` from every point (+inf, as the tree would say) and skips
    the tree.
    """

    def __init__(self, points: np.ndarray, max_distance: float = 0.03) -> None:
        from scipy import ndimage
        from scipy.spatial import cKDTree

        self.max_distance = float(max_distance)  # farther distances are reported as +inf
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        self.n_points = len(pts)
        self._tree = cKDTree(pts) if len(pts) else None
        if len(pts):
            k = _SCREEN_CELLS  # cells per max_distance
            cell = self.max_distance / k
            self._cell = cell
            self._origin = pts.min(axis=0) - (k + 1) * cell  # empty padding beyond the reach of a point
            idx = np.floor((pts - self._origin) / cell).astype(np.int64)
            shape = idx.max(axis=0) + k + 2
            occ = np.zeros(tuple(int(v) for v in shape), dtype=bool)
            occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
            # cell offsets whose two cells come closer than max_distance somewhere
            o = np.arange(-k - 1, k + 2)
            gx, gy, gz = np.meshgrid(o, o, o, indexing="ij")
            gap = np.sqrt(sum(np.maximum(np.abs(g) - 1, 0) ** 2 for g in (gx, gy, gz))) * cell
            self._near = ndimage.binary_dilation(occ, structure=gap < self.max_distance).ravel()
            self._shape = shape
            self._strides = np.array([shape[1] * shape[2], shape[2], 1])

    def distance(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        out = np.full(len(p), np.inf)
        if self._tree is None:
            return out
        idx = np.floor((p - self._origin) * (1.0 / self._cell)).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < self._shape), axis=1)
        near = np.flatnonzero(inside)
        near = near[self._near[idx[near] @ self._strides]]
        if len(near):
            d, _ = self._tree.query(p[near], k=1, distance_upper_bound=self.max_distance)
            out[near] = d
        return out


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
        self._sph_xy = self._sph_c[:, 0] + 1j * self._sph_c[:, 1]
        self.lower = arm.spec.joint_lower - 1e-9
        self.upper = arm.spec.joint_upper + 1e-9
        g = arm.groups
        self._near_column = np.flatnonzero(np.isin(g, _NEAR_COLUMN))
        self._near_link1 = np.flatnonzero(np.isin(g, _NEAR_LINK1))
        self._hand_reach = self._reach()
        if set(_NEAR_COLUMN) != set(_NEAR_LINK1):
            raise ValueError("the batched self check assumes one set of parts near the column and link 1")
        self._self_parts = [self._part_bounds(part) for part in _NEAR_COLUMN]
        self._fast_voxels = isinstance(self.voxels, VoxelObstacles)
        if self._fast_voxels:
            v = self.voxels
            self._lookup = v.lookup_flat
            self._strides = np.array([v.shape[1] * v.shape[2], v.shape[2], 1])
            self._vmax = np.asarray(v.shape) - 1
        self.n_checks = 0

    def _reach(self) -> float:
        """Largest horizontal distance from the wrist axis to the surface of a hand or quill sphere."""
        arm = self.arm
        reach = 0.0
        for q4 in (0.0, 1.0, 2.0):
            for opening in (0.0, arm.spec.gripper_max_opening):  # |affine in the finger|: max at an end
                c = arm.centres(np.array([0.0, 0.0, 0.1, q4]), opening)
                w = arm.joint_frame_rows(arm.j4_id)[:, 3]
                m = np.isin(arm.groups, ("hand", "quill"))
                reach = max(reach, float(np.max(np.hypot(c[m, 0] - w[0], c[m, 1] - w[1]) + arm.radii[m])))
        return reach

    def _part_bounds(self, group: str) -> tuple[np.ndarray, float, float, float]:
        """A part's spheres, its reach from the wrist axis and its height span about the wrist (m).

        Horizontal distances to the wrist axis do not depend on J4 and are affine in the
        finger travel, heights are constant relative to the wrist: the two finger extremes bound both.
        """
        arm = self.arm
        m = np.flatnonzero(arm.groups == group)
        reach, lo, hi = 0.0, math.inf, -math.inf
        for opening in (0.0, arm.spec.gripper_max_opening):
            c = arm.centres(np.array([0.0, 0.0, 0.1, 0.0]), opening)
            w = arm.joint_frame_rows(arm.j4_id)[:, 3]
            reach = max(reach, float(np.max(np.hypot(c[m, 0] - w[0], c[m, 1] - w[1]) + arm.radii[m])))
            lo = min(lo, float(np.min(c[m, 2] - arm.radii[m])) - float(w[2]))
            hi = max(hi, float(np.max(c[m, 2] + arm.radii[m])) - float(w[2]))
        return m, reach, lo, hi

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
        vals = self._lookup(idx @ self._strides)
        return v.raise_outside(c[:, 0], c[:, 1], c[:, 2], vals) if self.config.off_grid_bound else vals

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

    def sphere_gaps_batch(self, Q: np.ndarray, certify: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Per-sphere gaps (B, N) of configurations ``Q`` (B, 4) to everything (no margin).

        Exact where a gap is below :data:`EXACT_BELOW` (as :meth:`clearance`); a larger gap may
        be reported as a lower bound of itself that is still above it. ``certify``: also return
        gaps that are safe to extrapolate along a motion (see :func:`segment_valid`): a k-d
        tree's "farther than ``max_distance``" (+inf) becomes ``max_distance``, the distance
        it is known to exceed.
        """
        Q = np.asarray(Q, dtype=np.float64).reshape(-1, JOINT_DIM)
        xy, z, frames = self._centres_split(Q)
        r = self.arm.radii
        gaps = z - (r + self.config.floor_z)
        cert = None
        if self.voxels is not None:
            if self._fast_voxels:
                d = self._voxel_lookup(xy, z)
            else:
                c = np.stack([xy.real, xy.imag, z], axis=-1).reshape(-1, 3)
                d = self.voxels.distance(c).reshape(gaps.shape)
                if certify:
                    cert = np.minimum(gaps, np.minimum(d, self.voxels.max_distance) - r)
            gaps = np.minimum(gaps, d - r)
        if len(self._sph_r):
            dxy = xy[..., None] - self._sph_xy
            dz = z[..., None] - self._sph_c[:, 2]
            other = (np.sqrt(dxy.real ** 2 + dxy.imag ** 2 + dz ** 2) - self._sph_r).min(axis=2) - r
            gaps = np.minimum(gaps, other)
            if cert is not None:
                cert = np.minimum(cert, other)
        if self.config.self_collision:
            own = self._self_gaps_batch(xy, z, frames)
            gaps = np.minimum(gaps, own)
            if cert is not None:
                cert = np.minimum(cert, own)
        if not certify:
            return gaps
        return gaps, (gaps if cert is None else cert)

    def _centres_split(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]]:
        arm = self.arm
        if arm._chain is not None:
            return arm.centres_split(Q, self.gripper)
        c, frames = arm.centres_batch(Q, self.gripper)
        split = {j: (np.exp(1j * yaw), o[:, 0] + 1j * o[:, 1], o[:, 2]) for j, (yaw, o) in frames.items()}
        return c[..., 0] + 1j * c[..., 1], c[..., 2], split

    def _voxel_lookup(self, xy: np.ndarray, z: np.ndarray) -> np.ndarray:
        """:meth:`_voxel_distance` on split coordinates (clipping into the grid, then truncation: the same voxel)."""
        v = self.voxels
        inv = 1.0 / v.voxel_size
        hi = self._vmax
        mx, mn = np.maximum, np.minimum
        ix = mn(mx((xy.real - v.origin[0]) * inv, 0.0), hi[0]).astype(np.int64)
        iy = mn(mx((xy.imag - v.origin[1]) * inv, 0.0), hi[1]).astype(np.int64)
        iz = mn(mx((z - v.origin[2]) * inv, 0.0), hi[2]).astype(np.int64)
        vals = self._lookup(ix * self._strides[0] + iy * self._strides[1] + iz)
        return v.raise_outside(xy.real, xy.imag, z, vals) if self.config.off_grid_bound else vals

    def _self_gaps_batch(self, xy: np.ndarray, z: np.ndarray,
                         frames: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]) -> np.ndarray:
        """Per-sphere gaps (B, N) to the column and link 1 shapes (+inf for spheres not checked).

        Per part of the arm near them (the quill, the hand) and shape: exact where the part
        is near the shape; elsewhere the part's spheres get a lower bound above
        :data:`EXACT_BELOW` (the wrist's horizontal distance to the shape less the part's
        reach, or the height gap between the shape and the part's span), which spares the
        per-sphere distances.
        """
        arm = self.arm
        r = arm.radii
        out = np.full(xy.shape, np.inf)
        _, w4, wz = frames[arm.j4_id]
        boxes = []
        if arm.link1_boxes:
            e1, o1, z1 = frames[arm.j1_id]
            w_local = (w4 - o1) * np.conj(e1)  # (B,) wrist in J1's frame
            for centre, half in arm.link1_boxes:
                dx = np.maximum(np.abs(w_local.real - centre[0]) - half[0], 0.0)
                dy = np.maximum(np.abs(w_local.imag - centre[1]) - half[1], 0.0)
                boxes.append((centre, half, np.hypot(dx, dy), z1 + centre[2] - half[2], z1 + centre[2] + half[2]))
        for m, reach, z_rel_lo, z_rel_hi in self._self_parts:
            h_lo, h_hi = wz + z_rel_lo, wz + z_rel_hi  # (B,) the part's height span
            g = np.full((len(xy), len(m)), np.inf)
            for cxy, rad, z_lo, z_hi in arm.static_cylinders:
                c = complex(cxy[0], cxy[1])
                lb = np.maximum(np.abs(w4 - c) - rad - reach, np.maximum(z_lo - h_hi, h_lo - z_hi))
                if lb.min() > EXACT_BELOW:
                    g = np.minimum(g, lb[:, None])
                    continue
                radial = np.abs(xy[:, m] - c) - rad
                zm = z[:, m]
                out_z = np.maximum(np.maximum(z_lo - zm, zm - z_hi), 0.0)
                g = np.minimum(g, np.sqrt(np.maximum(radial, 0.0) ** 2 + out_z ** 2)
                               + np.minimum(np.maximum(radial, -out_z), 0.0) - r[m])
            local = None
            for centre, half, w_dist, b_lo, b_hi in boxes:
                lb = np.maximum(w_dist - reach, np.maximum(b_lo - h_hi, h_lo - b_hi))
                if lb.min() > EXACT_BELOW:
                    g = np.minimum(g, lb[:, None])
                    continue
                if local is None:
                    loc = (xy[:, m] - o1[:, None]) * np.conj(e1)[:, None]
                    local = (loc.real, loc.imag, z[:, m] - z1[:, None])
                d = [np.abs(local[k] - centre[k]) - half[k] for k in range(3)]
                outside = np.sqrt(sum(np.maximum(dk, 0.0) ** 2 for dk in d))
                inside = np.minimum(np.maximum(np.maximum(d[0], d[1]), d[2]), 0.0)
                g = np.minimum(g, outside + inside - r[m])
            out[:, m] = g
        return out

    def clearance_batch(self, Q: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`clearance` for configurations ``Q`` (B, 4) -> (B,)."""
        Q = np.asarray(Q, dtype=np.float64).reshape(-1, JOINT_DIM)
        self.n_checks += len(Q)
        return self.sphere_gaps_batch(Q).min(axis=1)

    def clearance_lines(self, lines: Sequence[np.ndarray], chunk: int = 256) -> np.ndarray:
        """Smallest :meth:`clearance_batch` of each joint path in ``lines`` (a list of (n_i, 4)), in few calls."""
        if not len(lines):
            return np.zeros(0)
        Q = np.concatenate([np.asarray(q, dtype=np.float64).reshape(-1, JOINT_DIM) for q in lines])
        per_state = np.concatenate([self.clearance_batch(Q[k:k + chunk]) for k in range(0, len(Q), chunk)])
        ends = np.cumsum([len(np.asarray(q).reshape(-1, JOINT_DIM)) for q in lines])
        return np.minimum.reduceat(per_state, np.concatenate([[0], ends[:-1]]))

    def within_limits(self, Q: np.ndarray) -> np.ndarray:
        Q = np.asarray(Q, dtype=np.float64).reshape(-1, JOINT_DIM)
        return np.all((Q >= self.lower) & (Q <= self.upper), axis=1)

    def valid_batch(self, Q: np.ndarray) -> np.ndarray:
        """Validity (bool (B,)) of configurations ``Q`` (B, 4): within limits and clear by the margin."""
        Q = np.asarray(Q, dtype=np.float64).reshape(-1, JOINT_DIM)
        ok = self.within_limits(Q)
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

    @property
    def certify_slack(self) -> float:
        """How much lower than its value at a nearby point the model's gap can read (m), per point.

        The voxel look-up is piecewise constant: a sample's voxel centre lies within half a
        voxel diagonal of the sample, so two samples' look-ups differ by at most their
        distance plus a voxel diagonal. The exact models (k-d tree, analytic shapes) are
        1-Lipschitz and need none.
        """
        return math.sqrt(3.0) * self.voxels.voxel_size if self._fast_voxels else 0.0

    def segment_valid(self, q0: np.ndarray, q1: np.ndarray, step: float = 0.01) -> bool:
        """Is every state of a straight joint-space segment at joint steps of ``step`` valid?

        The same answer as checking all ``ceil(max|q1 - q0| / step) + 1`` evenly spaced states
        (:meth:`segment_valid_dense`), from far fewer: see :func:`segments_valid`.
        """
        return segment_valid((self,), q0, q1, step)

    def segments_valid(self, segments: Sequence[tuple[np.ndarray, np.ndarray]], step: float = 0.01) -> np.ndarray:
        """:meth:`segment_valid` for many segments at once (bool array), in shared batched calls."""
        return segments_valid((self,), segments, step)

    def segment_valid_dense(self, q0: np.ndarray, q1: np.ndarray, step: float = 0.01) -> bool:
        """Reference for :meth:`segment_valid`: every evenly spaced state, in chunks of 64."""
        return _dense_segment_valid(self.valid_batch, q0, q1, step)

    def path_valid(self, path: np.ndarray, step: float = 0.01) -> bool:
        path = np.asarray(path, dtype=np.float64)
        return all(self.segment_valid(path[i], path[i + 1], step) for i in range(len(path) - 1))


def _dense_segment_valid(valid_batch: Callable[[np.ndarray], np.ndarray], q0: np.ndarray, q1: np.ndarray,
                         step: float) -> bool:
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    n = max(1, math.ceil(float(np.max(np.abs(q1 - q0))) / step))
    Q = q0 + (q1 - q0) * (np.arange(n + 1) / n)[:, None]
    for k in range(0, n + 1, 64):  # chunks bound memory and stop early on a hit
        if not valid_batch(Q[k:k + 64]).all():
            return False
    return True


def segment_valid(checkers: Sequence[CollisionChecker], q0: np.ndarray, q1: np.ndarray, step: float = 0.01,
                  coarse: int = 8) -> bool:
    """Is every evenly spaced state of a straight segment valid for at least one of ``checkers``?

    One segment of :func:`segments_valid`.
    """
    return bool(segments_valid(checkers, [(q0, q1)], step, coarse)[0])


def segments_valid(checkers: Sequence[CollisionChecker], segments: Sequence[tuple[np.ndarray, np.ndarray]],
                   step: float = 0.01, coarse: int = 8) -> np.ndarray:
    """For each straight segment ``(q0, q1)``: is every evenly spaced state valid for some checker?

    The states are those of the dense check, ``q0 + (q1 - q0) k / n`` for ``k = 0..n`` with
    ``n = ceil(max|q1 - q0| / step)``, and so is the answer; but only some are evaluated, all
    segments together in a few batched calls. First ``coarse + 1`` of them spread over each
    segment (a collision is usually found here), then intervals between evaluated states are
    either certified free or halved. An interval of ``j - i`` steps is certified by a checker
    when, for every sphere, its gaps ``g_i`` and ``g_j`` at the two ends satisfy
    ``g_i + g_j >= (j - i) b + 2 (margin + slack)``, where ``b`` bounds how far the sphere
    moves per step (:attr:`ArmSpheres.motion_bound`) and ``slack`` is the model's
    :attr:`CollisionChecker.certify_slack`: then no state in between can come closer than
    the margin to anything, so every state the dense check would evaluate there is valid.

    Checkers are asked in order, each only for the states the earlier ones reject (the
    cascade of :class:`CascadeChecker`); all share the gripper opening they were set to.
    """
    if not len(segments):
        return np.zeros(0, dtype=bool)
    if not checkers[0].config.certified_segments:
        return np.array([_dense_segment_valid(lambda Q: _cascade_valid(checkers, Q), a, b, step)
                         for a, b in segments], dtype=bool)
    A = np.array([np.asarray(a, dtype=np.float64) for a, _ in segments]).reshape(-1, JOINT_DIM)
    D = np.array([np.asarray(b, dtype=np.float64) for _, b in segments]).reshape(-1, JOINT_DIM) - A
    if any(c.arm.motion_bound is None for c in checkers):
        return np.array([_dense_segment_valid(lambda Q: _cascade_valid(checkers, Q), a, a + d, step)
                         for a, d in zip(A, D)])
    S = len(A)
    n = np.maximum(1, np.ceil(np.max(np.abs(D), axis=1) / step)).astype(np.int64)
    off = np.concatenate([[0], np.cumsum(n + 1)])  # segment k's states: off[k] .. off[k] + n[k]
    seg_of = np.repeat(np.arange(S), n + 1)
    gaps = [np.full((int(off[-1]), len(c.arm)), np.nan) for c in checkers]
    per_step = [(np.abs(D) / n[:, None]) @ c.arm.motion_bound.T for c in checkers]  # (S, N) m per step
    need = [2.0 * (c.config.margin + c.certify_slack) for c in checkers]
    alive = np.ones(S, dtype=bool)

    def evaluate(idx: np.ndarray) -> None:
        """Evaluate global states ``idx``; a segment with an invalid one dies."""
        k = seg_of[idx]
        Q = A[k] + D[k] * ((idx - off[k]) / n[k])[:, None]
        bad = ~checkers[0].within_limits(Q)
        todo = np.flatnonzero(~bad)
        for c, g in zip(checkers, gaps):
            if not len(todo):
                break
            c.n_checks += len(todo)
            valid_gaps, cert_gaps = c.sphere_gaps_batch(Q[todo], certify=True)
            g[idx[todo]] = cert_gaps
            todo = todo[valid_gaps.min(axis=1) < c.config.margin]
        bad[todo] = True
        alive[k[bad]] = False

    first = [off[k] + np.unique(np.round(np.linspace(0, n[k], min(n[k], coarse) + 1)).astype(np.int64))
             for k in range(S)]
    evaluate(np.concatenate(first))
    lo = np.concatenate([f[:-1] for f in first])
    hi = np.concatenate([f[1:] for f in first])
    while True:
        keep = (hi - lo > 1) & alive[seg_of[lo]]
        lo, hi = lo[keep], hi[keep]
        if not len(lo):
            return alive
        open_ = np.ones(len(lo), dtype=bool)
        k = seg_of[lo]
        for g, b, need_k in zip(gaps, per_step, need):
            # NaN (a state this checker did not evaluate) compares False: not certified by it.
            ok = np.all(g[lo] + g[hi] >= (hi - lo)[:, None] * b[k] + need_k, axis=1)
            open_ &= ~ok
        lo, hi = lo[open_], hi[open_]
        if not len(lo):
            return alive
        mid = (lo + hi) // 2
        evaluate(mid)
        lo, hi = np.concatenate([lo, mid]), np.concatenate([mid, hi])


def _cascade_valid(checkers: Sequence[CollisionChecker], Q: np.ndarray) -> np.ndarray:
    Q = np.asarray(Q, dtype=np.float64).reshape(-1, JOINT_DIM)
    ok = checkers[0].valid_batch(Q)
    for c in checkers[1:]:
        if ok.all():
            break
        todo = np.flatnonzero(~ok)
        ok[todo] = c.valid_batch(Q[todo])
    return ok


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
        return _cascade_valid(self.checkers, Q)

    def is_valid(self, q: np.ndarray) -> bool:
        return any(c.is_valid(q) for c in self.checkers)

    def segment_valid(self, q0: np.ndarray, q1: np.ndarray, step: float = 0.01) -> bool:
        """Every evenly spaced state valid for some checker (see :func:`segments_valid`)."""
        return segment_valid(self.checkers, q0, q1, step)

    def segments_valid(self, segments: Sequence[tuple[np.ndarray, np.ndarray]], step: float = 0.01) -> np.ndarray:
        return segments_valid(self.checkers, segments, step)

    def segment_valid_dense(self, q0: np.ndarray, q1: np.ndarray, step: float = 0.01) -> bool:
        return _dense_segment_valid(self.valid_batch, q0, q1, step)

    def path_valid(self, path: np.ndarray, step: float = 0.01) -> bool:
        path = np.asarray(path, dtype=np.float64)
        return all(self.segment_valid(path[i], path[i + 1], step) for i in range(len(path) - 1))
