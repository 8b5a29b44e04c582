"""Scene descriptions: plain, JSON-able data that fully determine one episode's world.

A layout function (``sim.layouts``) turns (state, seed) into a :class:`SceneSpec`; the plant
builder (``sim.plant``) turns the spec into PyBullet bodies. The spec is the sidecar that
rebuilds the episode (``StrawberryWorld.scene_description``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

Vec3 = tuple[float, float, float]
Rgba = tuple[float, float, float, float]

# Fixed geometry of the bench: a gutter on a stand in front of the arm (+x), metres, base frame.
GUTTER_FRONT_X = 0.62  # front wall of the gutter (towards the arm)
GUTTER_DEPTH_X = 0.14
GUTTER_TOP_Z = 0.46
GUTTER_HEIGHT = 0.10
GUTTER_LENGTH_Y = 0.80
STUB_LENGTH = 0.025  # the berry's own stem stub above the calyx (the part the gripper grasps)
STUB_RADIUS = 0.0028
PICK_ABOVE_CALYX = 0.012  # picking point: on the stub, this far above the calyx
STEM_RADIUS = 0.0016


def _vec(v: Any) -> Vec3:
    t = tuple(float(c) for c in v)
    if len(t) != 3:
        raise ValueError(f"expected a 3-vector, got {v!r}")
    return t  # type: ignore[return-value]


@dataclass(frozen=True)
class BerrySpec:
    """One strawberry on its peduncle.

    ``stem``: polyline from the fixed anchor (the truss end) to the peduncle's free end, where
    the breakable joint holds the top of the berry's stub. The berry hangs along the last
    segment. ``stem_torque`` (N·m) and ``stem_gain`` set the spring-like joint motors.
    """

    stem: tuple[Vec3, ...]
    radius: float
    height: float
    mass: float
    ripe: bool
    color: Rgba
    stem_torque: float
    stem_gain: float
    detach_force_n: float
    role: str = ""  # e.g. "target", "front", "left" (documentation and tests)

    def __post_init__(self) -> None:
        object.__setattr__(self, "stem", tuple(_vec(p) for p in self.stem))
        object.__setattr__(self, "color", tuple(float(c) for c in self.color))
        if len(self.stem) < 3:
            raise ValueError("a peduncle needs at least two segments")
        if not (0.008 <= self.radius <= 0.03 and 0.005 <= self.mass <= 0.05):
            raise ValueError(f"berry radius {self.radius} or mass {self.mass} unrealistic")
        if self.stem_torque <= 0 or self.stem_gain <= 0 or self.detach_force_n <= 0:
            raise ValueError("stem_torque, stem_gain and detach_force_n must be positive")


@dataclass(frozen=True)
class LeafSpec:
    """A trifoliate leaf on a compliant petiole (polyline from its anchor to the blade base).

    The blade's face points along ``face`` (roughly; made perpendicular to the last petiole
    segment). ``physical`` leaves collide and spring back; others are static decoration.
    """

    petiole: tuple[Vec3, ...]
    face: Vec3
    leaflet_length: float
    leaflet_width: float
    color: Rgba
    stem_torque: float
    stem_gain: float
    physical: bool = True
    role: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "petiole", tuple(_vec(p) for p in self.petiole))
        object.__setattr__(self, "face", _vec(self.face))
        object.__setattr__(self, "color", tuple(float(c) for c in self.color))
        if len(self.petiole) < 2:
            raise ValueError("a petiole needs at least one segment")
        if self.leaflet_length <= 0 or self.leaflet_width <= 0:
            raise ValueError("leaflet size must be positive")


@dataclass(frozen=True)
class LightSpec:
    direction: Vec3
    color: Vec3
    ambient: float
    diffuse: float
    specular: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "direction", _vec(self.direction))
        object.__setattr__(self, "color", _vec(self.color))


@dataclass(frozen=True)
class SceneSpec:
    """Everything needed to rebuild one episode's world (besides the SimConfig)."""

    state: int
    seed: int
    berries: tuple[BerrySpec, ...]
    leaves: tuple[LeafSpec, ...]
    target_index: int
    initial_qpos: tuple[float, float, float, float]
    light: LightSpec
    gutter_y: float  # centre of the gutter along y
    crowns: tuple[Vec3, ...]  # plant crowns in the gutter (decoration)

    def __post_init__(self) -> None:
        if not 0 <= self.target_index < len(self.berries):
            raise ValueError(f"target_index {self.target_index} out of range")
        if not self.berries[self.target_index].ripe:
            raise ValueError("the target must be a ripe berry")
        object.__setattr__(self, "initial_qpos", tuple(float(v) for v in self.initial_qpos))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SceneSpec:
        return cls(
            state=int(d["state"]), seed=int(d["seed"]),
            berries=tuple(BerrySpec(**{**b, "stem": tuple(map(tuple, b["stem"]))}) for b in d["berries"]),
            leaves=tuple(LeafSpec(**{**lf, "petiole": tuple(map(tuple, lf["petiole"]))}) for lf in d["leaves"]),
            target_index=int(d["target_index"]), initial_qpos=tuple(d["initial_qpos"]),
            light=LightSpec(**d["light"]), gutter_y=float(d["gutter_y"]),
            crowns=tuple(tuple(c) for c in d["crowns"]),
        )
