"""The SCARA arm's model: one source of truth for geometry, limits, gripper and cameras.

Everything that needs a number about the arm (URDF, kinematics, simulator, hardware
calibration, policies) reads it from :class:`ScaraSpec`. The URDF in ``robot/assets`` is
generated from the default spec by :func:`write_urdf`; a test keeps the two in step.

Frames (all right-handed, z up, metres and radians):

* ``base_link``: the column's foot on the table; +x points towards the plants.
* J1 (revolute, z) at the top of the column; link 1 of length ``link1_length``.
* J2 (revolute, z) at the elbow; link 2 of length ``link2_length``.
* J3 (prismatic, z) at the end of link 2: the quill; positive lifts the wrist.
* J4 (revolute, z) the wrist; the gripper points along the wrist's +x.
* ``tcp``: the tool point between the fingertips, where the peduncle is grasped.
* ``<camera>_optical_frame``: OpenCV convention (x right, y down, z forward).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

JOINT_NAMES: tuple[str, ...] = ("j1", "j2", "j3", "j4")
FINGER_JOINT_NAMES: tuple[str, ...] = ("finger_left_joint", "finger_right_joint")
JOINT_DIM = 4
ACTION_DIM = 5
END_POSE_DIM = 6
END_POSE_FIELDS: tuple[str, ...] = ("x", "y", "z", "roll", "pitch", "yaw")
TCP_FRAME = "tcp"
WRIST_UP = "wrist_up"
WRIST_DOWN = "wrist_down"
CAMERA_NAMES: tuple[str, ...] = (WRIST_UP, WRIST_DOWN)

ASSET_DIR = Path(__file__).resolve().parent / "assets"
URDF_PATH = ASSET_DIR / "scara.urdf"


@dataclass(frozen=True)
class JointSpec:
    """One arm joint: type, limits (rad or m), velocity (rad/s or m/s) and effort (Nm or N)."""

    name: str
    kind: str  # "revolute" or "prismatic"
    lower: float
    upper: float
    velocity: float
    effort: float

    def __post_init__(self) -> None:
        if self.kind not in ("revolute", "prismatic"):
            raise ValueError(f"joint {self.name}: kind must be revolute or prismatic, got {self.kind!r}")
        if not self.lower < self.upper:
            raise ValueError(f"joint {self.name}: lower limit {self.lower} must be below upper {self.upper}")
        if self.velocity <= 0 or self.effort <= 0:
            raise ValueError(f"joint {self.name}: velocity and effort limits must be positive")


@dataclass(frozen=True)
class CameraSpec:
    """A wrist camera: mount on the wrist link, optics and default resolution.

    ``pitch`` tilts the optical axis about the wrist's y axis; positive looks down.
    ``fov_v`` is the vertical field of view (PyBullet's convention).
    """

    name: str
    xyz: tuple[float, float, float]
    pitch: float
    fov_v_deg: float
    has_depth: bool
    near: float
    far: float
    width: int = 128
    height: int = 96
    model: str = ""

    def __post_init__(self) -> None:
        if not 0 < self.fov_v_deg < 180:
            raise ValueError(f"camera {self.name}: fov_v_deg must lie in (0, 180)")
        if not 0 < self.near < self.far:
            raise ValueError(f"camera {self.name}: need 0 < near < far")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera {self.name}: resolution must be positive")

    @property
    def link_name(self) -> str:
        return f"{self.name}_camera_link"

    @property
    def optical_frame(self) -> str:
        return f"{self.name}_optical_frame"

    def intrinsics(self, width: int | None = None, height: int | None = None) -> np.ndarray:
        """3x3 pinhole matrix for an image of the given size (pixel centres at integers)."""
        w = self.width if width is None else width
        h = self.height if height is None else height
        if w <= 0 or h <= 0:
            raise ValueError(f"image size must be positive, got {w}x{h}")
        fy = h / (2.0 * math.tan(math.radians(self.fov_v_deg) / 2.0))
        return np.array([[fy, 0.0, (w - 1) / 2.0], [0.0, fy, (h - 1) / 2.0], [0.0, 0.0, 1.0]])


def _default_joints() -> tuple[JointSpec, ...]:
    return (
        JointSpec("j1", "revolute", -2.6, 2.6, velocity=2.0, effort=60.0),
        JointSpec("j2", "revolute", -2.5, 2.5, velocity=2.5, effort=40.0),
        JointSpec("j3", "prismatic", 0.0, 0.30, velocity=0.25, effort=200.0),
        JointSpec("j4", "revolute", -2.9, 2.9, velocity=3.0, effort=10.0),
    )


def _default_cameras() -> tuple[CameraSpec, ...]:
    return (
        # Intel RealSense D405-like: RGB-D, short range; only RGB feeds the learned policy.
        CameraSpec(WRIST_UP, xyz=(0.02, 0.0, 0.045), pitch=math.radians(20.0), fov_v_deg=58.0,
                   has_depth=True, near=0.03, far=1.5, model="Intel RealSense D405 (RGB-D)"),
        # Low-cost USB webcam under the gripper, looking slightly up at the cluster.
        CameraSpec(WRIST_DOWN, xyz=(0.02, 0.0, -0.035), pitch=math.radians(-10.0), fov_v_deg=50.0,
                   has_depth=False, near=0.02, far=1.5, model="USB webcam (RGB)"),
    )


@dataclass(frozen=True)
class ScaraSpec:
    """Geometry and limits of the 4-DoF SCARA with gripper, sized for table-top strawberries."""

    column_height: float = 0.30
    link1_length: float = 0.30
    link2_length: float = 0.25
    quill_drop: float = 0.18  # wrist sits this far below link 2 at j3 = 0
    palm_length: float = 0.06
    finger_length: float = 0.045
    tcp_offset: float = 0.095  # wrist axis to the point between the fingertips, along wrist +x
    finger_travel: float = 0.02  # each finger; opening = 2 * finger position
    gripper_velocity: float = 0.08  # opening speed, m/s
    gripper_force: float = 20.0  # N per finger
    joints: tuple[JointSpec, ...] = field(default_factory=_default_joints)
    cameras: tuple[CameraSpec, ...] = field(default_factory=_default_cameras)

    def __post_init__(self) -> None:
        if tuple(j.name for j in self.joints) != JOINT_NAMES:
            raise ValueError(f"joints must be named {JOINT_NAMES}")
        kinds = tuple(j.kind for j in self.joints)
        if kinds != ("revolute", "revolute", "prismatic", "revolute"):
            raise ValueError(f"SCARA joint kinds must be R, R, P, R; got {kinds}")
        for name in ("column_height", "link1_length", "link2_length", "palm_length",
                     "finger_length", "tcp_offset", "finger_travel", "gripper_velocity",
                     "gripper_force"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive")
        if self.tcp_offset > self.palm_length + self.finger_length:
            raise ValueError("tcp_offset must lie within the fingers")
        if len({c.name for c in self.cameras}) != len(self.cameras):
            raise ValueError("camera names must be unique")

    # ---- limits as arrays -------------------------------------------------------------
    @property
    def joint_lower(self) -> np.ndarray:
        return np.array([j.lower for j in self.joints])

    @property
    def joint_upper(self) -> np.ndarray:
        return np.array([j.upper for j in self.joints])

    @property
    def joint_velocity(self) -> np.ndarray:
        return np.array([j.velocity for j in self.joints])

    @property
    def gripper_max_opening(self) -> float:
        return 2.0 * self.finger_travel

    @property
    def action_lower(self) -> np.ndarray:
        return np.append(self.joint_lower, 0.0)

    @property
    def action_upper(self) -> np.ndarray:
        return np.append(self.joint_upper, self.gripper_max_opening)

    @property
    def wrist_z_range(self) -> tuple[float, float]:
        """Height of the wrist (and the TCP) over the base at the ends of J3's travel."""
        z0 = self.column_height - self.quill_drop
        return z0 + self.joints[2].lower, z0 + self.joints[2].upper

    def camera(self, name: str) -> CameraSpec:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise ValueError(f"unknown camera {name!r}; known: {[c.name for c in self.cameras]}")

    def home(self) -> np.ndarray:
        """A folded, safe pose facing +x with the gripper at mid height."""
        lo, hi = self.joint_lower[2], self.joint_upper[2]
        return np.array([-0.9, 1.8, 0.5 * (lo + hi), -0.9])


DEFAULT_SPEC = ScaraSpec()


# ---- URDF generation -------------------------------------------------------------------
def _inertial(mass: float, ixx: float = 1e-4) -> str:
    return (f'<inertial><origin xyz="0 0 0"/><mass value="{mass:g}"/>'
            f'<inertia ixx="{ixx:g}" ixy="0" ixz="0" iyy="{ixx:g}" iyz="0" izz="{ixx:g}"/></inertial>')


def _box(xyz: tuple[float, float, float], size: tuple[float, float, float], material: str) -> str:
    o = " ".join(f"{v:g}" for v in xyz)
    s = " ".join(f"{v:g}" for v in size)
    geom = f'<geometry><box size="{s}"/></geometry>'
    return (f'<visual><origin xyz="{o}"/>{geom}<material name="{material}"/></visual>'
            f'<collision><origin xyz="{o}"/>{geom}</collision>')


def _cylinder(xyz: tuple[float, float, float], radius: float, length: float, material: str) -> str:
    o = " ".join(f"{v:g}" for v in xyz)
    geom = f'<geometry><cylinder radius="{radius:g}" length="{length:g}"/></geometry>'
    return (f'<visual><origin xyz="{o}"/>{geom}<material name="{material}"/></visual>'
            f'<collision><origin xyz="{o}"/>{geom}</collision>')


def _joint(name: str, kind: str, parent: str, child: str, xyz: tuple[float, ...],
           rpy: tuple[float, ...] = (0.0, 0.0, 0.0), axis: tuple[float, ...] | None = None,
           limit: tuple[float, float, float, float] | None = None) -> str:
    o = f'<origin xyz="{" ".join(f"{v:.9g}" for v in xyz)}" rpy="{" ".join(f"{v:.12g}" for v in rpy)}"/>'
    a = f'<axis xyz="{" ".join(f"{v:g}" for v in axis)}"/>' if axis else ""
    lim = (f'<limit lower="{limit[0]:g}" upper="{limit[1]:g}" velocity="{limit[2]:g}" effort="{limit[3]:g}"/>'
           if limit else "")
    return f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>{o}{a}{lim}</joint>'


def urdf_text(spec: ScaraSpec = DEFAULT_SPEC) -> str:
    """The URDF of ``spec`` as a string; PyBullet and Pinocchio both load it."""
    j1, j2, j3, j4 = spec.joints
    links: list[str] = []
    joints: list[str] = []
    h = spec.column_height
    links.append('<link name="base_link">' + _inertial(5.0, 0.05)
                 + _cylinder((0, 0, 0.01), 0.09, 0.02, "grey")
                 + _cylinder((0, 0, h / 2), 0.045, h - 0.03, "grey") + "</link>")
    l1, l2 = spec.link1_length, spec.link2_length
    links.append('<link name="link1">' + _inertial(1.5, 0.01)
                 + _box((l1 / 2, 0, 0.025), (l1 + 0.06, 0.07, 0.05), "white") + "</link>")
    links.append('<link name="link2">' + _inertial(1.0, 0.005)
                 + _box((l2 / 2, 0, 0.075), (l2 + 0.06, 0.06, 0.05), "white") + "</link>")
    quill = spec.quill_drop + 0.05
    links.append('<link name="quill">' + _inertial(0.3, 1e-3)
                 + _cylinder((0, 0, quill / 2 + 0.02), 0.012, quill, "steel") + "</link>")
    p, f = spec.palm_length, spec.finger_length
    links.append('<link name="wrist">' + _inertial(0.2, 1e-4)
                 + _box((p / 2, 0, 0), (p, 0.05, 0.03), "black") + "</link>")
    for side, sign in (("left", 1.0), ("right", -1.0)):
        links.append(f'<link name="finger_{side}">' + _inertial(0.02, 1e-6)
                     + _box((f / 2, sign * 0.003, 0), (f, 0.006, 0.02), "orange") + "</link>")
    links.append(f'<link name="{TCP_FRAME}">' + _inertial(1e-4, 1e-8) + "</link>")
    for cam in spec.cameras:
        links.append(f'<link name="{cam.link_name}">' + _inertial(0.03, 1e-6)
                     + _box((-0.01, 0, 0), (0.02, 0.04, 0.025), "black") + "</link>")
        links.append(f'<link name="{cam.optical_frame}">' + _inertial(1e-4, 1e-8) + "</link>")

    joints.append(_joint("j1", "revolute", "base_link", "link1", (0, 0, h), axis=(0, 0, 1),
                         limit=(j1.lower, j1.upper, j1.velocity, j1.effort)))
    joints.append(_joint("j2", "revolute", "link1", "link2", (l1, 0, 0), axis=(0, 0, 1),
                         limit=(j2.lower, j2.upper, j2.velocity, j2.effort)))
    joints.append(_joint("j3", "prismatic", "link2", "quill", (l2, 0, -spec.quill_drop), axis=(0, 0, 1),
                         limit=(j3.lower, j3.upper, j3.velocity, j3.effort)))
    joints.append(_joint("j4", "revolute", "quill", "wrist", (0, 0, 0), axis=(0, 0, 1),
                         limit=(j4.lower, j4.upper, j4.velocity, j4.effort)))
    for side, sign in (("left", 1.0), ("right", -1.0)):
        joints.append(_joint(f"finger_{side}_joint", "prismatic", "wrist", f"finger_{side}",
                             (p, 0, 0), axis=(0, sign, 0),
                             limit=(0.0, spec.finger_travel, spec.gripper_velocity / 2, spec.gripper_force)))
    joints.append(_joint(f"{TCP_FRAME}_joint", "fixed", "wrist", TCP_FRAME, (spec.tcp_offset, 0, 0)))
    for cam in spec.cameras:
        joints.append(_joint(f"{cam.name}_camera_joint", "fixed", "wrist", cam.link_name, cam.xyz,
                             rpy=(0.0, cam.pitch, 0.0)))
        joints.append(_joint(f"{cam.name}_optical_joint", "fixed", cam.link_name, cam.optical_frame,
                             (0, 0, 0), rpy=(-math.pi / 2, 0.0, -math.pi / 2)))

    materials = (
        '<material name="grey"><color rgba="0.5 0.5 0.5 1"/></material>'
        '<material name="white"><color rgba="0.9 0.9 0.9 1"/></material>'
        '<material name="steel"><color rgba="0.7 0.7 0.75 1"/></material>'
        '<material name="black"><color rgba="0.1 0.1 0.1 1"/></material>'
        '<material name="orange"><color rgba="0.95 0.5 0.1 1"/></material>'
    )
    body = "\n  ".join([materials, *links, *joints])
    return f'<?xml version="1.0"?>\n<!-- generated by robot.model.write_urdf; do not edit -->\n<robot name="scara">\n  {body}\n</robot>\n'


def write_urdf(path: Path = URDF_PATH, spec: ScaraSpec = DEFAULT_SPEC) -> Path:
    """Write the URDF of ``spec`` to ``path`` and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(urdf_text(spec))
    return path


if __name__ == "__main__":
    print(write_urdf())
