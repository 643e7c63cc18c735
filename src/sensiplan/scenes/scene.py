"""Scene files: workspace, obstacles, robot shape, start/goal, bounds, waypoints, rings, events.

A scene is a TOML file (format in ``scenes/README.md``) validated with pydantic v2. Every error is
a ``SceneError`` whose message names the file, the field and the offending value, e.g.
``window.toml: obstacles[2].half_extents: expected 3 positive finite numbers, got [1, -2, 0]``.
Lengths in m, velocities in m/s, accelerations in m/s^2, angles in degrees in the file (fields
ending ``_deg``) and radians in the loaded ``Scene``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import tomllib
import warnings
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StrictBool,
    ValidationError,
    model_validator,
)

from sensiplan.scenes.geometry import (
    rotation_from_quaternion,
    rotation_from_yaw_pitch_roll_deg,
    rotation_z,
    rotation_z_to_axis,
)
from sensiplan.steering.bounds import SteeringBounds, stop_velocity_change
from sensiplan.steering.state import FlatState
from sensiplan.trajectory import straight_pass

BUILTIN_SCENES = ("window", "rings")
#: ``[planning]`` values (the same as sensiplan.planners.sampling.YAW_MODES / SAMPLING_MODES).
YAW_MODES = ("free", "fixed", "goal", "velocity")
SAMPLING_MODES = ("guided", "uniform")

# Defaults from reference.md: the robot body box (0.50 x 0.50 x 0.19 m, body z from -0.15 to 0.04)
# and the authors' Kinospline bounds (x, y, z, yaw).
DEFAULT_ROBOT_HALF_EXTENTS = (0.25, 0.25, 0.095)
DEFAULT_ROBOT_CENTER = (0.0, 0.0, -0.055)
DEFAULT_V_MAX = (5.0, 5.0, 5.0, 0.5)
DEFAULT_A_MAX = (1.5, 1.5, 1.5, 0.25)
DEFAULT_J_MAX = (15.0, 15.0, 15.0, 8.0)
DEFAULT_S_MAX = (30.0, 30.0, 30.0, 16.0)
#: Largest |coordinate| and size [m] a scene may give (workspace, obstacles, robot, states,
#: rings): 10 km fits any indoor or outdoor scene; far larger finite values (1e308) overflow
#: the planners' arithmetic to inf / NaN.
MAX_COORDINATE_M = 1e4
#: Largest |angle| [deg] a scene may give (yaw_deg, yaw_pitch_roll_deg): ten turns.
MAX_ANGLE_DEG = 3600.0
#: Largest component of a direction, a quaternion or a steering bound (m/s, m/s^2, ...): any
#: real one is far below; 1e308 overflowed a quaternion's norm (an identity rotation) and a
#: speed bound's steering durations (inf, no edge ever connected).
MAX_COMPONENT = 1e6
#: Mesh formats read as text (decoded here as UTF-8, else Latin-1: trimesh would need the
#: optional charset_normalizer package for anything not UTF-8).
TEXT_MESH_TYPES = ("obj", "off")


class SceneError(ValueError):
    """A scene file is malformed or describes an impossible problem."""


# ----------------------------------------------------------------------------- field validators
def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _limit_text(limit: float | None, unit: str) -> str:
    return "" if limit is None else f" of magnitude at most {limit:g}{unit}"


def _vector(
    n: int,
    positive: bool = False,
    nonnegative: bool = False,
    nonzero: bool = False,
    limit: float | None = None,
    unit: str = "",
):
    kind = "positive finite " if positive else "non-negative finite " if nonnegative else "finite "
    what = f"expected {n} {kind}numbers" + (" (not all zero)" if nonzero else "")
    too_large = f"expected {n} {kind}numbers" + _limit_text(limit, unit)

    def check(value: Any) -> list[float]:
        if not isinstance(value, list | tuple) or len(value) != n:
            raise ValueError(what)
        if not all(_is_number(x) for x in value):
            raise ValueError(what)
        if limit is not None and not all(abs(x) <= limit for x in value):
            raise ValueError(too_large)
        if positive and not all(x > 0 for x in value):
            raise ValueError(what)
        if nonnegative and not all(x >= 0 for x in value):
            raise ValueError(what)
        if nonzero and not any(x != 0 for x in value):
            raise ValueError(what)
        return [float(x) for x in value]

    return BeforeValidator(check)


def _scalar(
    positive: bool = False, nonnegative: bool = False, limit: float | None = None, unit: str = ""
):
    what = (
        "expected a positive finite number"
        if positive
        else (
            "expected a non-negative finite number" if nonnegative else "expected a finite number"
        )
    )

    def check(value: Any) -> float:
        if not _is_number(value):
            raise ValueError(what)
        if limit is not None and not abs(value) <= limit:
            raise ValueError(what + _limit_text(limit, unit))
        if positive and not value > 0:
            raise ValueError(what)
        if nonnegative and not value >= 0:
            raise ValueError(what)
        return float(value)

    return BeforeValidator(check)


Vec3 = Annotated[list[float], _vector(3)]
Vec4 = Annotated[list[float], _vector(4)]
Vec6 = Annotated[list[float], _vector(6)]
Vec12 = Annotated[list[float], _vector(12)]
PositiveVec3 = Annotated[list[float], _vector(3, positive=True)]
PositiveVec4 = Annotated[list[float], _vector(4, positive=True, limit=MAX_COMPONENT)]
NonNegativeVec6 = Annotated[list[float], _vector(6, nonnegative=True)]
Direction3 = Annotated[list[float], _vector(3, nonzero=True, limit=MAX_COMPONENT)]
Quaternion = Annotated[list[float], _vector(4, nonzero=True, limit=MAX_COMPONENT)]
Number = Annotated[float, _scalar()]
PositiveNumber = Annotated[float, _scalar(positive=True)]
NonNegativeNumber = Annotated[float, _scalar(nonnegative=True)]
# Bounded coordinates, sizes and angles (MAX_COORDINATE_M, MAX_ANGLE_DEG)
Point3 = Annotated[list[float], _vector(3, limit=MAX_COORDINATE_M, unit=" m")]
Size3 = Annotated[list[float], _vector(3, positive=True, limit=MAX_COORDINATE_M, unit=" m")]
Size = Annotated[float, _scalar(positive=True, limit=MAX_COORDINATE_M, unit=" m")]
NonNegativeSize = Annotated[float, _scalar(nonnegative=True, limit=MAX_COORDINATE_M, unit=" m")]
Angle = Annotated[float, _scalar(limit=MAX_ANGLE_DEG, unit=" deg")]
Angle3 = Annotated[list[float], _vector(3, limit=MAX_ANGLE_DEG, unit=" deg")]


def _scene_name(value: Any) -> str:
    # The name becomes part of the default output folder out/<command>-<name>.
    what = (
        "expected a non-empty name without '/', '\\' or NUL, and not '.' or '..' "
        "(it names the output folder out/<command>-<name>)"
    )
    if not isinstance(value, str):
        raise ValueError("expected a string")
    if not value.strip() or value in (".", "..") or any(c in value for c in "/\\\0"):
        raise ValueError(what)
    return value


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class _Oriented(_Strict):
    yaw_pitch_roll_deg: Angle3 | None = None
    quaternion: Quaternion | None = None

    @model_validator(mode="after")
    def _one_orientation(self):
        if self.yaw_pitch_roll_deg is not None and self.quaternion is not None:
            raise ValueError("give either yaw_pitch_roll_deg or quaternion, not both")
        return self

    def rotation(self) -> np.ndarray:
        if self.quaternion is not None:
            return rotation_from_quaternion(np.array(self.quaternion))
        if self.yaw_pitch_roll_deg is not None:
            return rotation_from_yaw_pitch_roll_deg(np.array(self.yaw_pitch_roll_deg))
        return np.eye(3)


class BoxSpec(_Oriented):
    kind: Literal["box"]
    name: str = ""
    center: Point3
    half_extents: Size3


class SphereSpec(_Strict):
    kind: Literal["sphere"]
    name: str = ""
    center: Point3
    radius: Size


class CylinderSpec(_Strict):
    kind: Literal["cylinder"]
    name: str = ""
    center: Point3
    axis: Direction3 = [0.0, 0.0, 1.0]
    radius: Size
    length: Size


class MeshSpec(_Oriented):
    kind: Literal["mesh"]
    name: str = ""
    path: str
    position: Point3 = [0.0, 0.0, 0.0]
    scale: PositiveNumber = 1.0


ObstacleSpec = Annotated[
    BoxSpec | SphereSpec | CylinderSpec | MeshSpec, Field(discriminator="kind")
]


class WorkspaceSpec(_Strict):
    min: Point3
    max: Point3

    @model_validator(mode="after")
    def _ordered(self):
        if not all(lo < hi for lo, hi in zip(self.min, self.max, strict=True)):
            raise ValueError(
                f"min must be below max on every axis (min {self.min}, max {self.max})"
            )
        return self


class RobotSpec(_Strict):
    half_extents: Size3 = list(DEFAULT_ROBOT_HALF_EXTENTS)
    center: Point3 = list(DEFAULT_ROBOT_CENTER)
    perch_tip: Point3 | None = None

    @model_validator(mode="after")
    def _centre_of_own_box(self):
        # The default centre offset is the reference body's (its box hangs 5.5 cm below the
        # body origin); a box of the user's own size without a centre is centred on the body
        # origin (a 12 cm drone's box had sat 3-8 cm below it, not containing it).
        if "half_extents" in self.model_fields_set and "center" not in self.model_fields_set:
            self.center = [0.0, 0.0, 0.0]
        return self


class StateSpec(_Strict):
    position: Point3
    yaw_deg: Angle = 0.0
    velocity: Vec3 = [0.0, 0.0, 0.0]
    acceleration: Vec3 = [0.0, 0.0, 0.0]
    yaw_rate_deg_s: Number = 0.0
    yaw_acceleration_deg_s2: Number = 0.0

    def vector(self) -> np.ndarray:
        """Flat state [x, y, z, yaw, vx, vy, vz, yaw_rate, ax, ay, az, yaw_acc] (SI, rad)."""
        return np.array(
            [
                *self.position,
                math.radians(self.yaw_deg),
                *self.velocity,
                math.radians(self.yaw_rate_deg_s),
                *self.acceleration,
                math.radians(self.yaw_acceleration_deg_s2),
            ]
        )


class WaypointSpec(StateSpec):
    accuracy: StrictBool = False
    # half length [m] of the straight constant-velocity pass of an accuracy waypoint (0: none)
    pass_length: NonNegativeSize = 0.3

    @model_validator(mode="after")
    def _straight_pass(self):
        moving = any(v != 0 for v in self.velocity)
        if self.accuracy and self.pass_length > 0 and moving:
            if any(a != 0 for a in self.acceleration) or self.yaw_acceleration_deg_s2 != 0:
                raise ValueError(
                    "an accuracy waypoint with a straight pass (pass_length > 0) needs zero "
                    "acceleration and yaw_acceleration_deg_s2 (or pass_length = 0)"
                )
            if self.yaw_rate_deg_s != 0:
                raise ValueError(
                    "an accuracy waypoint with a straight pass (pass_length > 0) needs "
                    "yaw_rate_deg_s = 0 (or pass_length = 0)"
                )
        return self


class BoundsSpec(_Strict):
    v_max: PositiveVec4 = list(DEFAULT_V_MAX)
    a_max: PositiveVec4 = list(DEFAULT_A_MAX)
    j_max: PositiveVec4 = list(DEFAULT_J_MAX)
    s_max: PositiveVec4 = list(DEFAULT_S_MAX)


class RingSpec(_Strict):
    center: Point3
    yaw_deg: Angle | None = None
    axis: Direction3 | None = None
    inner_radius: Size

    @model_validator(mode="after")
    def _one_direction(self):
        if (self.yaw_deg is None) == (self.axis is None):
            raise ValueError("give exactly one of yaw_deg or axis")
        return self


class OverridesSpec(_Strict):
    delta_p: NonNegativeVec6 | None = None
    gains: Annotated[list[float], _vector(12, positive=True)] | None = None
    input_min: Vec4 | None = None
    input_max: Vec4 | None = None


#: The latest time an event may fire [s]: one day, far beyond any planned flight (an event at
#: 1e300 s was accepted and still widened the planners' parameter box).
MAX_EVENT_TIME_S = 86400.0


def _when(value: Any) -> str | float:
    what = (
        f'expected a time in s (a number from 0 to {MAX_EVENT_TIME_S:g}) or "ring:<index>"'
    )
    if _is_number(value):
        if not 0 <= value <= MAX_EVENT_TIME_S:
            raise ValueError(what)
        return float(value)
    if isinstance(value, str) and value.startswith("ring:") and value[5:].isdigit():
        return value
    raise ValueError(what)


class EventSpec(_Strict):
    when: Annotated[str | float, BeforeValidator(_when)]
    delta_param: Vec6


def _one_of(names: tuple[str, ...]):
    what = "expected one of " + ", ".join(f'"{n}"' for n in names)

    def check(value: Any) -> str:
        if not isinstance(value, str) or value not in names:
            raise ValueError(what)
        return value

    return BeforeValidator(check)


class PlanningSpec(_Strict):
    yaw: Annotated[str, _one_of(YAW_MODES)] | None = None
    sampling: Annotated[str, _one_of(SAMPLING_MODES)] | None = None


class SceneSpec(_Strict):
    name: Annotated[str, BeforeValidator(_scene_name)]
    workspace: WorkspaceSpec
    robot: RobotSpec = RobotSpec()
    start: StateSpec
    goal: StateSpec
    bounds: BoundsSpec = BoundsSpec()
    obstacles: list[ObstacleSpec] = []
    waypoints: list[WaypointSpec] = []
    rings: list[RingSpec] = []
    overrides: OverridesSpec = OverridesSpec()
    events: list[EventSpec] = []
    planning: PlanningSpec = PlanningSpec()


# ----------------------------------------------------------------------------- loaded scene
@dataclass(frozen=True)
class Box:
    """Oriented box: world centre (3,) [m], rotation (3, 3) body->world, half extents (3,) [m]."""

    center: np.ndarray
    rotation: np.ndarray
    half_extents: np.ndarray
    name: str = ""
    kind: str = "box"


@dataclass(frozen=True)
class Sphere:
    center: np.ndarray
    radius: float
    name: str = ""
    kind: str = "sphere"


@dataclass(frozen=True)
class Cylinder:
    """Solid cylinder: centre (3,), rotation (z column = axis), radius and half length [m]."""

    center: np.ndarray
    rotation: np.ndarray
    radius: float
    half_length: float
    name: str = ""
    kind: str = "cylinder"

    @property
    def axis(self) -> np.ndarray:
        return self.rotation[:, 2]


@dataclass(frozen=True)
class Mesh:
    """Triangle surface in world coordinates: vertices (V, 3) [m], faces (F, 3) int."""

    vertices: np.ndarray
    faces: np.ndarray
    path: str
    name: str = ""
    kind: str = "mesh"

    @property
    def triangles(self) -> np.ndarray:
        return self.vertices[self.faces]


Obstacle = Box | Sphere | Cylinder | Mesh


@dataclass(frozen=True)
class RobotShape:
    """Body-frame collision box: half extents (3,) [m] around a centre offset (3,) [m]; optional
    perch tip (3,) [m] in the body frame (the point that must pass through rings)."""

    half_extents: np.ndarray
    center: np.ndarray
    perch_tip: np.ndarray | None = None


@dataclass(frozen=True)
class Waypoint:
    """A desired state on the way: flat 12-vector, accuracy flag (part of A-Optim's list_d) and
    pass_length_m [m]: an accuracy waypoint that moves is flown as a straight constant-velocity
    pass reaching this far before and after it (0: no pass)."""

    state: np.ndarray  # flat 12-vector
    accuracy: bool
    pass_length_m: float = 0.3

    @property
    def has_pass(self) -> bool:
        """An accuracy waypoint with a moving state and a positive pass length."""
        return bool(self.accuracy and self.pass_length_m > 0 and np.any(self.state[4:7] != 0))

    @property
    def position(self) -> np.ndarray:
        return self.state[0:3]


@dataclass(frozen=True)
class Ring:
    """A ring to catch: centre (3,) [m], unit axis (3,), inner radius [m]."""

    center: np.ndarray
    axis: np.ndarray
    inner_radius: float


@dataclass(frozen=True)
class ParameterEvent:
    """Parameter change ``delta_param`` added to the true parameters from an instant on: ``when`` is
    a time [s] from the trajectory start or ``"ring:<i>"`` (the perch tip passing ring i)."""

    when: str | float
    delta_param: np.ndarray

    @property
    def ring_index(self) -> int | None:
        return int(self.when[5:]) if isinstance(self.when, str) else None


@dataclass(frozen=True)
class Scene:
    """A loaded, validated scene (see module docstring for units)."""

    name: str
    workspace_min: np.ndarray
    workspace_max: np.ndarray
    obstacles: tuple[Obstacle, ...]
    robot: RobotShape
    start: FlatState
    goal: FlatState
    bounds: SteeringBounds
    waypoints: tuple[Waypoint, ...] = ()
    rings: tuple[Ring, ...] = ()
    delta_p: np.ndarray | None = None
    gains: np.ndarray | None = None
    input_min: np.ndarray | None = None
    input_max: np.ndarray | None = None
    events: tuple[ParameterEvent, ...] = ()
    source: str = ""
    obstacle_labels: tuple[str, ...] = field(default=())
    yaw_mode: str | None = None  # [planning] yaw (None: not set in the file)
    sampling_mode: str | None = None  # [planning] sampling

    def label(self, index: int) -> str:
        """``obstacles[i] (name)`` for messages."""
        return self.obstacle_labels[index] if self.obstacle_labels else f"obstacles[{index}]"


def scene_digest(scene: Scene) -> str:
    """SHA-256 (hex) of everything a loaded scene holds but names, its file path and the mesh
    files' paths: geometry (meshes as loaded), robot, start, goal, bounds, waypoints, rings,
    overrides, events and planning modes (the same scene in another folder has the same
    digest). Comments and layout of the file do not enter; an edited number does. Outputs
    record it so that a resumed or repeated run can tell whether the scene changed."""
    digest = hashlib.sha256()

    def feed(value: Any) -> None:
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            digest.update(type(value).__name__.encode())
            for item in dataclasses.fields(value):
                if item.name not in ("name", "source", "obstacle_labels", "path"):
                    digest.update(item.name.encode())
                    feed(getattr(value, item.name))
        elif isinstance(value, np.ndarray):
            array = np.ascontiguousarray(value, dtype=float)
            digest.update(repr(array.shape).encode() + array.tobytes())
        elif isinstance(value, tuple | list):
            digest.update(f"[{len(value)}".encode())
            for item in value:
                feed(item)
        else:
            digest.update(repr(value).encode())

    feed(scene)
    return digest.hexdigest()


# ----------------------------------------------------------------------------- loading
def _format_loc(loc: tuple) -> str:
    text = ""
    previous = None
    for part in loc:
        if isinstance(part, int):
            text += f"[{part}]"
        elif (
            previous is not None
            and isinstance(previous, int)
            and part in ("box", "sphere", "cylinder", "mesh")
            and text.startswith("obstacles")
        ):
            pass  # the discriminated-union tag pydantic inserts after obstacles[i]
        else:
            text += ("." if text else "") + str(part)
        previous = part
    return text


def _format_value(value: Any) -> str:
    try:
        return json.dumps(value)
    except (TypeError, ValueError):
        return repr(value)


def _validation_message(filename: str, error: ValidationError) -> str:
    lines = []
    for err in error.errors():
        loc = _format_loc(err["loc"])
        kind = err["type"]
        if kind == "missing":
            lines.append(f"{filename}: {loc}: missing required field")
            continue
        if kind == "extra_forbidden":
            lines.append(f"{filename}: {loc}: unknown field, got {_format_value(err['input'])}")
            continue
        if kind == "union_tag_invalid":
            tag = err.get("ctx", {}).get("tag")
            lines.append(
                f'{filename}: {loc}.kind: expected one of "box", "sphere", "cylinder", '
                f'"mesh", got {_format_value(tag)}'
            )
            continue
        if kind == "union_tag_not_found":
            lines.append(f"{filename}: {loc}.kind: missing required field")
            continue
        msg = err["msg"].removeprefix("Value error, ")
        value = err["input"]
        if isinstance(value, dict):
            lines.append(f"{filename}: {loc or '(top level)'}: {msg}")
        else:
            lines.append(f"{filename}: {loc}: {msg}, got {_format_value(value)}")
    # One line (the CLI prints bad input as one line): the file once, then every problem.
    prefix = f"{filename}: "
    return prefix + "; ".join(line.removeprefix(prefix) for line in lines)


def _resolve(name_or_path: str | Path) -> tuple[str, str, Path]:
    """(file label, TOML text, directory for relative paths)."""
    text_name = str(name_or_path)
    if text_name in BUILTIN_SCENES:
        if Path(text_name).is_file():  # the user may mean either: say which one, never guess
            raise SceneError(
                f"{text_name}: names both the built-in scene and a file in this folder; "
                f"write ./{text_name} for the file (or run elsewhere for the built-in)"
            )
        resource = resources.files("sensiplan.scenes") / "builtin" / f"{text_name}.toml"
        with resources.as_file(resource) as path:
            return path.name, path.read_text(encoding="utf-8-sig"), path.parent
    path = Path(name_or_path)
    if not path.exists():
        raise SceneError(
            f"{text_name}: no such scene file (built-in scenes: {', '.join(BUILTIN_SCENES)})"
        )
    return path.name, path.read_text(encoding="utf-8-sig"), path.parent.resolve()


def _mesh_file(path: Path) -> tuple[io.BytesIO, str]:
    """(file object, trimesh file type) of a mesh file, with any text made UTF-8.

    trimesh decodes non-UTF-8 text (and binary STL headers) with charset_normalizer, an optional
    package; decoding here (UTF-8, else Latin-1, which never fails) keeps it out of the way."""
    data = path.read_bytes()
    file_type = path.suffix.lower().lstrip(".")
    declared = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
    binary_stl = file_type == "stl" and len(data) == 84 + 50 * declared
    if file_type == "stl" and not binary_stl and b"\0" in data[:84] and len(data) >= 84:
        # binary (its header holds NUL bytes) but not 84 + 50 n bytes long: cut short or padded
        raise ValueError(
            f"truncated or padded binary STL: its header says {declared} triangles "
            f"({84 + 50 * declared} bytes), the file has {len(data)} bytes"
        )
    if binary_stl:
        data = b" " * 80 + data[80:]  # the 80-byte header is free text, unused here
    elif file_type in TEXT_MESH_TYPES or file_type == "stl":
        if b"\0" in data:
            raise ValueError(f"binary data in a text .{file_type} file")
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            text = data.decode("latin-1")
        data = text.encode("utf-8")
    return io.BytesIO(data), file_type


def _read_mesh(path: Path, process: bool) -> Any:
    """trimesh's mesh of a file (text formats decoded by ``_mesh_file``), with the warnings that
    numpy raises inside trimesh on odd values silenced: the caller's checks name the fault in
    one line."""
    import trimesh

    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        file_type = path.suffix.lower().lstrip(".")
        if file_type in TEXT_MESH_TYPES or file_type == "stl":
            file_obj, file_type = _mesh_file(path)
            return trimesh.load(file_obj, file_type=file_type, force="mesh", process=process)
        # other formats from the path, so that files beside it (glTF buffers) resolve
        return trimesh.load(path, force="mesh", process=process)


def _load_mesh(filename: str, loc: str, spec: MeshSpec, base_dir: Path) -> Mesh:
    path = (base_dir / spec.path).resolve()
    if path.is_dir():
        raise SceneError(
            f"{filename}: {loc}.path: is a folder, not a mesh file, got {_format_value(spec.path)}"
        )
    if not path.is_file():
        raise SceneError(f"{filename}: {loc}.path: file not found, got {_format_value(spec.path)}")
    try:
        mesh = _read_mesh(path, process=True)
    except ImportError as exc:  # a format whose trimesh reader needs an optional package
        raise SceneError(
            f"{filename}: {loc}.path: cannot read .{path.suffix.lower().lstrip('.')} meshes "
            f"here (trimesh needs {exc.name or exc}), got {_format_value(spec.path)}"
        ) from exc
    except Exception as exc:  # trimesh raises many kinds; name the file either way
        raise SceneError(
            f"{filename}: {loc}.path: cannot read mesh ({exc}), got {_format_value(spec.path)}"
        ) from exc
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    if faces.ndim != 2 or len(faces) == 0:
        # trimesh's processing drops faces on non-finite vertices: name that cause if it is one
        raw = _read_mesh(path, process=False)
        raw_vertices = np.asarray(getattr(raw, "vertices", np.zeros((0, 3))), dtype=float)
        bad = np.flatnonzero(~np.all(np.isfinite(raw_vertices), axis=-1))
        if len(bad) and len(getattr(raw, "faces", ())):
            raise SceneError(
                f"{filename}: {loc}.path: mesh vertex {int(bad[0])} (0-based) is not finite "
                f"({_format_value(raw_vertices[bad[0]].tolist())}), got "
                f"{_format_value(spec.path)}"
            )
        raise SceneError(
            f"{filename}: {loc}.path: mesh has no triangles, got {_format_value(spec.path)}"
        )
    vertices = np.asarray(mesh.vertices, dtype=float) * spec.scale
    vertices = vertices @ spec.rotation().T + np.array(spec.position)
    if not np.all(np.abs(vertices) <= MAX_COORDINATE_M):
        raise SceneError(
            f"{filename}: {loc}.path: mesh vertices (after scale and position) must have "
            f"coordinates of magnitude at most {MAX_COORDINATE_M:g} m, got "
            f"{_format_value(spec.path)}"
        )
    return Mesh(vertices=vertices, faces=faces, path=str(path), name=spec.name)


def _build_obstacle(filename: str, index: int, spec: Any, base_dir: Path) -> Obstacle:
    if isinstance(spec, BoxSpec):
        return Box(np.array(spec.center), spec.rotation(), np.array(spec.half_extents), spec.name)
    if isinstance(spec, SphereSpec):
        return Sphere(np.array(spec.center), spec.radius, spec.name)
    if isinstance(spec, CylinderSpec):
        return Cylinder(
            np.array(spec.center),
            rotation_z_to_axis(np.array(spec.axis)),
            spec.radius,
            spec.length / 2.0,
            spec.name,
        )
    return _load_mesh(filename, f"obstacles[{index}]", spec, base_dir)


def _flat_state(vector: np.ndarray) -> FlatState:
    return FlatState(vector)


def _steering_bounds(spec: BoundsSpec) -> SteeringBounds:
    return SteeringBounds(
        np.array(spec.v_max), np.array(spec.a_max), np.array(spec.j_max), np.array(spec.s_max)
    )


def scene_from_dict(data: dict, filename: str = "<scene>", base_dir: Path | None = None) -> Scene:
    """Validate a parsed TOML dictionary and build the Scene (checks start/goal feasibility)."""
    base_dir = base_dir or Path.cwd()
    try:
        spec = SceneSpec.model_validate(data)
    except ValidationError as exc:
        raise SceneError(_validation_message(filename, exc)) from None

    obstacles = tuple(
        _build_obstacle(filename, i, o, base_dir) for i, o in enumerate(spec.obstacles)
    )
    labels = tuple(
        f"obstacles[{i}]" + (f" ({o.name})" if o.name else "") for i, o in enumerate(spec.obstacles)
    )
    rings = []
    for ring in spec.rings:
        if ring.axis is not None:
            axis = np.array(ring.axis) / np.linalg.norm(ring.axis)
        else:
            axis = rotation_z(math.radians(ring.yaw_deg))[:, 0]
        rings.append(Ring(np.array(ring.center), axis, ring.inner_radius))
    for i, event in enumerate(spec.events):
        if isinstance(event.when, str) and int(event.when[5:]) >= len(rings):
            raise SceneError(
                f"{filename}: events[{i}].when: the scene has {len(rings)} rings, got "
                f"{_format_value(event.when)}"
            )
        if isinstance(event.when, str) and spec.robot.perch_tip is None:
            raise SceneError(
                f"{filename}: events[{i}].when: a ring event needs robot.perch_tip, "
                f"got {_format_value(event.when)}"
            )
    ov = spec.overrides
    if (
        ov.input_min is not None
        and ov.input_max is not None
        and not all(lo < hi for lo, hi in zip(ov.input_min, ov.input_max, strict=True))
    ):
        raise SceneError(
            f"{filename}: overrides.input_max: must exceed input_min "
            f"{_format_value(ov.input_min)} on every rotor, got "
            f"{_format_value(ov.input_max)}"
        )

    arr = lambda v: None if v is None else np.array(v, dtype=float)
    scene = Scene(
        name=spec.name,
        workspace_min=np.array(spec.workspace.min),
        workspace_max=np.array(spec.workspace.max),
        obstacles=obstacles,
        robot=RobotShape(
            np.array(spec.robot.half_extents),
            np.array(spec.robot.center),
            arr(spec.robot.perch_tip),
        ),
        start=_flat_state(spec.start.vector()),
        goal=_flat_state(spec.goal.vector()),
        bounds=_steering_bounds(spec.bounds),
        waypoints=tuple(Waypoint(w.vector(), w.accuracy, w.pass_length) for w in spec.waypoints),
        rings=tuple(rings),
        delta_p=arr(ov.delta_p),
        gains=arr(ov.gains),
        input_min=arr(ov.input_min),
        input_max=arr(ov.input_max),
        events=tuple(ParameterEvent(e.when, np.array(e.delta_param)) for e in spec.events),
        source=filename,
        obstacle_labels=labels,
        yaw_mode=spec.planning.yaw,
        sampling_mode=spec.planning.sampling,
    )
    _check_bound_scales(scene, filename)
    _check_states(scene, filename, spec)
    _check_rings(scene, filename)
    return scene


def _check_rings(scene: Scene, filename: str) -> None:
    """Refuse a ring whose opening (centre +- inner radius across its axis) is not inside the
    workspace, or whose centre lies inside an obstacle: the robot could not pass it."""
    from sensiplan.scenes.collision import CollisionChecker

    lo, hi = np.asarray(scene.workspace_min, float), np.asarray(scene.workspace_max, float)
    # the ring centre as a 1 mm cube: an obstacle it touches blocks the opening's middle
    point = dataclasses.replace(
        scene, robot=RobotShape(np.full(3, 1e-3), np.zeros(3), None), rings=()
    )
    checker = CollisionChecker(point, backend="coal") if scene.rings else None
    for index, ring in enumerate(scene.rings):
        hit = checker.colliding_obstacles(np.asarray(ring.center, float), np.eye(3))
        if hit:
            raise SceneError(
                f"{filename}: rings[{index}].center: the ring's centre lies inside "
                f"{', '.join(scene.label(i) for i in hit)}, so it cannot be passed, got "
                f"{_format_value(np.asarray(ring.center).tolist())}"
            )
        axis = np.asarray(ring.axis, float) / np.linalg.norm(ring.axis)
        # half extent of the opening's disc along each world axis: r sqrt(1 - a_i^2)
        reach = ring.inner_radius * np.sqrt(np.clip(1.0 - axis**2, 0.0, 1.0))
        center = np.asarray(ring.center, float)
        if np.any(center - reach < lo) or np.any(center + reach > hi):
            raise SceneError(
                f"{filename}: rings[{index}].center: the ring's opening (inner radius "
                f"{ring.inner_radius:g} m) is not inside the workspace "
                f"{lo.tolist()}..{hi.tolist()}, got {_format_value(center.tolist())}"
            )


#: The longest a planned motion may take to cross the workspace at v_max, or to reach one
#: bound from the next lower derivative's (v_max / a_max, a_max / j_max, j_max / s_max) [s]:
#: a bound that slow makes every steering solve a day-long trajectory (v_max = 1e-6 m/s hung
#: the planner's warm-up).
MAX_BOUND_TIME_S = 3600.0


def _check_bound_scales(scene: Scene, filename: str) -> None:
    """Refuse steering bounds so small that trajectories would last longer than
    MAX_BOUND_TIME_S (one line naming the field and the axis)."""
    bounds = scene.bounds
    dofs = ("x", "y", "z", "yaw")
    span = np.append(np.asarray(scene.workspace_max) - np.asarray(scene.workspace_min), np.pi)
    crossing = span / np.asarray(bounds.v_max, float)
    checks = [("v_max", crossing, "crossing the workspace (yaw: half a turn) at v_max takes")]
    for name, lower, upper in (("a_max", bounds.v_max, bounds.a_max),
                               ("j_max", bounds.a_max, bounds.j_max),
                               ("s_max", bounds.j_max, bounds.s_max)):  # fmt: skip
        lower_name = {"a_max": "v_max", "j_max": "a_max", "s_max": "j_max"}[name]
        checks.append((name, np.asarray(lower, float) / np.asarray(upper, float),
                       f"reaching {lower_name} at {name} takes"))  # fmt: skip
    for name, seconds, what in checks:
        over = ~(seconds <= MAX_BOUND_TIME_S)
        if over.any():
            axis = int(np.argmax(over))
            value = getattr(bounds, name)
            raise SceneError(
                f"{filename}: bounds.{name}: {what} {float(seconds[axis]):.3g} s on "
                f"{dofs[axis]} (at most {MAX_BOUND_TIME_S:g} s), got "
                f"{_format_value(np.asarray(value).tolist())}"
            )


def _check_states(scene: Scene, filename: str, spec: SceneSpec) -> None:
    """Refuse start/goal/waypoints in collision, outside the workspace or beyond the bounds."""
    from sensiplan.scenes.collision import CollisionChecker

    checker = CollisionChecker(scene, backend="coal")
    v_max, a_max = np.array(spec.bounds.v_max), np.array(spec.bounds.a_max)
    states = [("start", spec.start), ("goal", spec.goal)] + [
        (f"waypoints[{i}]", w) for i, w in enumerate(spec.waypoints)
    ]
    for label, state in states:
        vector = state.vector()
        velocity = vector[4:8]
        acceleration = vector[8:12]
        for what, value, bound in (
            ("velocity", velocity, v_max),
            ("acceleration", acceleration, a_max),
        ):
            over = np.abs(value) > bound * (1 + 1e-12)
            if over.any():
                dof = ["x", "y", "z", "yaw"][int(np.argmax(over))]
                raise SceneError(
                    f"{filename}: {label}: {what} beyond the steering bounds on {dof} "
                    f"(bound {_format_value(bound.tolist())}), got {_format_value(value.tolist())}"
                )
        # the velocity reached while the acceleration is brought to 0 (jerk and snap bounded)
        for as_goal, role in ((False, "start"), (True, "goal")):
            if label != role and not label.startswith("waypoints"):
                continue
            braked = velocity + (-1.0 if as_goal else 1.0) * stop_velocity_change(
                acceleration, scene.bounds.j_max, scene.bounds.s_max
            )
            over = np.abs(braked) > v_max * (1 + 1e-9)
            if over.any():
                dof = ["x", "y", "z", "yaw"][int(np.argmax(over))]
                raise SceneError(
                    f"{filename}: {label}: bringing the acceleration to 0 within the jerk and "
                    f"snap bounds takes the velocity beyond v_max on {dof} (reaches "
                    f"{_format_value(braked.tolist())}, bound {_format_value(v_max.tolist())})"
                )
        position = vector[0:3][None]
        rotation = rotation_z(vector[3])[None]
        if not checker.inside_workspace(position, rotation)[0]:
            raise SceneError(
                f"{filename}: {label}.position: robot box leaves the workspace "
                f"{scene.workspace_min.tolist()}..{scene.workspace_max.tolist()}, "
                f"got {_format_value(list(state.position))}"
            )
        hit = checker.colliding_obstacles(position[0], rotation[0])
        if hit:
            raise SceneError(
                f"{filename}: {label}.position: robot at rest collides with "
                f"{', '.join(scene.label(i) for i in hit)}, got "
                f"{_format_value(list(state.position))}"
            )
    for i, waypoint in enumerate(scene.waypoints):
        if waypoint.has_pass:
            _check_straight_pass(checker, scene, filename, i, waypoint)
            _check_pass_direction(scene, filename, i, waypoint)


def _check_pass_direction(scene: Scene, filename: str, index: int, waypoint: Waypoint) -> None:
    """Refuse an accuracy waypoint that puts the perch tip (level, at the waypoint's yaw) on a
    ring's centre, within its inner radius, but flies against the ring's axis or along its
    plane: a catch is a crossing along the axis, so such a pass never catches (a review got
    0 catches and a warning about another crossing)."""
    if scene.robot.perch_tip is None:
        return
    position, velocity = waypoint.state[0:3], waypoint.state[4:7]
    tip = position + rotation_z(waypoint.state[3]) @ scene.robot.perch_tip
    for j, ring in enumerate(scene.rings):
        if np.linalg.norm(tip - ring.center) > ring.inner_radius:
            continue
        along = float(velocity @ ring.axis)
        if along <= 1e-9 * max(float(np.linalg.norm(velocity)), 1.0):
            raise SceneError(
                f"{filename}: waypoints[{index}].velocity: the waypoint puts the perch tip on "
                f"rings[{j}]'s centre but flies {'against' if along < 0 else 'across'} its axis "
                f"{_format_value(ring.axis.round(6).tolist())} (velocity . axis = {along:.3g} "
                "m/s): a catch is a crossing along the axis; turn the velocity or the ring, got "
                f"{_format_value(velocity.tolist())}")


def _check_straight_pass(checker: Any, scene: Scene, filename: str, index: int,
                         waypoint: Waypoint) -> None:
    """Refuse an accuracy waypoint whose straight pass (``straight_pass``, flown as it is, with
    no planning) leaves the workspace or meets an obstacle: checked every 1 cm along the line
    (a review's 5 m pass ended in "leg planning invalid_goal")."""
    flown, _ = straight_pass(waypoint.state, waypoint.pass_length_m)
    ends = flown.position[[0, -1]]
    count = max(2, math.ceil(float(np.linalg.norm(ends[1] - ends[0])) / 0.01) + 1)
    points = ends[0] + np.linspace(0.0, 1.0, count)[:, None] * (ends[1] - ends[0])
    rotations = np.repeat(rotation_z(waypoint.state[3])[None], count, axis=0)
    field = f"{filename}: waypoints[{index}].pass_length"
    what = (f"the straight pass of {waypoint.pass_length_m:g} m before and after the waypoint "
            f"(from {_format_value(ends[0].round(3).tolist())} to "
            f"{_format_value(ends[1].round(3).tolist())} m)")
    outside = ~checker.inside_workspace(points, rotations)
    if outside.any():
        at = points[int(np.argmax(outside))]
        raise SceneError(f"{field}: {what} takes the robot box out of the workspace at "
                         f"{_format_value(at.round(3).tolist())}; shorten it, got "
                         f"{waypoint.pass_length_m:g}")
    for point, rotation in zip(points, rotations, strict=True):
        hit = checker.colliding_obstacles(point, rotation)
        if hit:
            raise SceneError(f"{field}: {what} meets {', '.join(scene.label(i) for i in hit)} "
                             f"at {_format_value(point.round(3).tolist())}; shorten it, got "
                             f"{waypoint.pass_length_m:g}")


def load_scene(name_or_path: str | Path) -> Scene:
    """Load a built-in scene by name ("window", "rings") or a TOML scene file by path."""
    filename, text, base_dir = _resolve(name_or_path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{filename}: not valid TOML ({exc})") from None
    return scene_from_dict(data, filename, base_dir)


def event_margin(scene: Scene, param_dim: int) -> np.ndarray:
    """(param_dim,) per parameter max(sum of the events' increases, sum of their decreases): the
    changes of any set of fired events sum to within +- this margin, so the true parameters stay
    within nominal +- (delta_p + margin) whichever events have fired, and tubes over that box
    cover every event without knowing when it fires (a planner's edge carries no time). It is
    conservative: the truth is one-sided (a payload only adds mass), the box is symmetric."""
    deltas = [np.asarray(event.delta_param, dtype=float) for event in scene.events]
    if any(d.shape != (int(param_dim),) for d in deltas):
        wrong = next(len(d) for d in deltas if d.shape != (int(param_dim),))
        raise ValueError(f"{scene.source or scene.name}: events change {wrong} parameters, "
                         f"the system has {int(param_dim)}")
    if not deltas:
        return np.zeros(int(param_dim))
    stacked = np.stack(deltas)
    return np.maximum(np.maximum(stacked, 0.0).sum(axis=0), -np.minimum(stacked, 0.0).sum(axis=0))


def check_scene_parameters(
    scene: Scene, system: Any, delta_p: np.ndarray, delta_p_field: str = "overrides.delta_p"
) -> None:
    """Refuse (SceneError) a scene whose true parameters leave the system's physical range.

    ``delta_p`` is the uncertainty box in use, ``delta_p_field`` where it came from (a scene
    field or an option, for the message). Checked with
    ``system.parameter_bound_violation``: the box corner nominal - delta_p, then that corner
    plus the decreases of every event's delta_param (events may fire in any order), and the
    corner nominal + delta_p with the increases. Generic: the bounds are the system's
    ``param_lower_bounds`` and ``param_upper_bounds`` (nothing is checked without them)."""
    deltas = [event.delta_param for event in scene.events]
    found = system.parameter_bound_violation(delta_p, deltas)
    if found is None:
        return
    step, index, value = found
    name = system.param_names[index]
    corner, bound = system.parameter_bound_text(index, value)
    changes = "decreases" if corner.endswith("- delta_p") else "increases"
    if step < 0:
        where = delta_p_field
        got = np.asarray(delta_p, dtype=float).tolist()
        how = f"box corner {corner}"
    else:
        where = f"events[{step}].delta_param"
        got = np.asarray(scene.events[step].delta_param, dtype=float).tolist()
        how = f"box corner {corner} plus the {changes} of " + (
            f"events[0..{step}]" if step else "events[0]"
        )
    prefix = "" if where.startswith("--") else f"{scene.source or '<scene>'}: "
    raise SceneError(
        f"{prefix}{where}: the true {name} reaches {value:.6g} ({how}); "
        f"{bound}, got {_format_value(got)}"
    )
