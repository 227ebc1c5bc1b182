"""The cell's scene: arms, harness board, fixtures, cable; defaults, the TOML loader and writer.

Defaults are the paper's Table III board (four fixtures P1..P4 with the offsets
U1 δz = -10 mm, C1 δz = +5 mm, C3 δz = +5 mm, C3 δz = 0). A TOML scene file
overrides any part of it; see ``sim/assets/table3.toml`` for every key.
``scene_to_toml`` writes a whole scene as such a file (a trial's cell as built,
for the sim process to build the very same one).
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from common.errors import ConfigError
from sim.clips import CLIP_CATALOGUE, ClipSpec, clip_spec

ASSETS = Path(__file__).parent / "assets"
DEFAULT_SCENE_FILE = ASSETS / "table3.toml"


@dataclass(frozen=True)
class CableVariant:
    """One of the paper's cables (Table II): they differ in radius."""

    name: str
    radius_m: float
    mass_per_m_kg: float
    young_pa: float = 2.5e7  # EI = E π r^4 / 4: 5e-3 N m^2 for M


CABLE_VARIANTS: dict[str, CableVariant] = {
    "L": CableVariant("L", 0.0045, 0.080),
    "M": CableVariant("M", 0.0040, 0.065),
    "S": CableVariant("S", 0.0025, 0.030),
}


@dataclass(frozen=True)
class Fixture:
    """A clip mounted on the board.

    Attributes:
        name: pose name, e.g. "P1".
        clip: catalogue name of the clip, e.g. "U1".
        xy_m: throat centre on the board, world x, y [m].
        yaw_deg: rotation about world z of the clip's object frame; at -90 the
            insertion direction y is world +x and the cable tangent x is world -y.
        dz_m: z offset of this fixture from the board's design plane [m] — the
            offset vision cannot see.
    """

    name: str
    clip: str
    xy_m: tuple[float, float]
    yaw_deg: float = -90.0
    dz_m: float = 0.0
    # The clip's description; None: the catalogue's entry ``clip`` (a scene
    # file's [clips] tables give their own).
    spec: ClipSpec = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.spec is None:
            object.__setattr__(self, "spec", clip_spec(self.clip))  # raises on an unknown clip
        elif self.spec.name != self.clip:
            raise ConfigError(
                f"fixtures.{self.name}.clip", self.clip, f"must name its spec {self.spec.name!r}"
            )
        if not abs(self.dz_m) <= 0.03:
            raise ConfigError(f"fixtures.{self.name}.dz_m", self.dz_m, "must be within [-0.03, 0.03] m")

    @property
    def yaw_rad(self) -> float:
        return math.radians(self.yaw_deg)


@dataclass(frozen=True)
class ArmMount:
    """Base pose of one arm in the world."""

    name: str
    base_xyz_m: tuple[float, float, float]
    base_yaw_deg: float = 0.0


@dataclass(frozen=True)
class Board:
    """The harness board: a slab whose top is the fixtures' design plane."""

    center_xy_m: tuple[float, float] = (0.55, 0.0)
    half_size_xy_m: tuple[float, float] = (0.15, 0.32)
    top_z_m: float = 0.05
    thickness_m: float = 0.02


@dataclass(frozen=True)
class CableSetup:
    """The cable and where it starts.

    The master arm holds the cable's end all along; the follower holds it
    ``span_m`` along the cable from that end, so the two hands hold a segment
    of ``span_m`` across a clip, and the rest of the cable (the tail) trails
    behind the follower. The cable starts straight along the x axis of
    ``start_fixture``, ``approach_m`` in front of the clip (along -y) at the
    clip's design height, with the held segment centred on the clip. With
    ``length_m == span_m`` the hands hold the two ends.
    """

    variant: str = "M"
    # The Table III route pulls ~0.35 m of cable through the clips: 0.48 m
    # leaves a tail behind P1 at the end.
    length_m: float = 0.48
    segments: int = 32
    start_fixture: str = "P1"
    approach_m: float = 0.02
    span_m: float = 0.12
    master: str = "right"
    # Where along the cable the hands hold it, off the clip's centre along x [m].
    grasp_offset_m: float = 0.0

    def __post_init__(self) -> None:
        if self.variant not in CABLE_VARIANTS:
            raise ConfigError("cable.variant", self.variant, f"must be one of {sorted(CABLE_VARIANTS)}")
        if not 0.08 <= self.length_m <= 1.0:
            raise ConfigError("cable.length_m", self.length_m, "must be within [0.08, 1.0] m")
        if type(self.segments) is not int or not 4 <= self.segments <= 80:
            raise ConfigError("cable.segments", self.segments, "must be an integer within [4, 80]")
        if not 0.0 <= self.approach_m <= 0.2:
            raise ConfigError("cable.approach_m", self.approach_m, "must be within [0, 0.2] m")
        if not 0.04 <= self.span_m <= self.length_m:
            raise ConfigError(
                "cable.span_m", self.span_m, f"must be within [0.04, length_m = {self.length_m}] m"
            )
        if not abs(self.grasp_offset_m) <= 0.02:
            raise ConfigError("cable.grasp_offset_m", self.grasp_offset_m, "must be within [-0.02, 0.02] m")
        if self.master not in ("left", "right"):
            raise ConfigError("cable.master", self.master, "must be 'left' or 'right'")
        spacing = self.length_m / self.segments
        if abs(self.span_m / spacing - round(self.span_m / spacing)) > 1e-6:
            raise ConfigError(
                "cable.span_m", self.span_m, f"must be a whole number of segments of {spacing:.6g} m"
            )

    @property
    def spacing_m(self) -> float:
        """Rest length of one cable segment [m]."""
        return self.length_m / self.segments

    @property
    def follower(self) -> str:
        """The arm that grasps the cable only while a clip is fixed."""
        return "left" if self.master == "right" else "right"

    @property
    def cable(self) -> CableVariant:
        return CABLE_VARIANTS[self.variant]


@dataclass(frozen=True)
class SensorModel:
    """How ``O_F_ext_hat_K`` departs from the true contact wrench (``sim.sensor`` has the sources).

    The real robot estimates the external wrench from joint torques with a model
    of the arm: the estimate carries sensor noise, under acceleration the model
    error ``m_e * xdd`` (the paper's ``f_ext_c = f_c + m_e * xdd``), the torque
    sensors' offsets and the model's error mapped through the Jacobian (a
    pose-dependent bias), unmodelled friction, and its filter's lag.
    """

    force_noise_n: float = 0.15  # standard deviation per axis [N]
    torque_noise_nm: float = 0.02  # [Nm]
    model_error_mass_kg: float = 0.4  # m_e [kg]
    # Per joint, standard deviation of the torque sensors' fixed offsets [Nm].
    joint_offset_std_nm: float = 0.1
    # Relative standard deviation, per joint, of the dynamic model's error [-].
    dynamic_model_error: float = 0.01
    # The joints' unmodelled friction reads as external torque.
    friction_in_estimate: bool = True
    # First-order low-pass of the estimate [Hz]; 0: none.
    filter_cutoff_hz: float = 50.0
    # Age of the estimate when it is reported [ms], whole control periods.
    latency_ms: float = 1.0

    def __post_init__(self) -> None:
        limits = {
            "force_noise_n": 10.0,
            "torque_noise_nm": 5.0,
            "model_error_mass_kg": 10.0,
            "joint_offset_std_nm": 5.0,
            "dynamic_model_error": 0.5,
            "filter_cutoff_hz": 1000.0,
            "latency_ms": 20.0,
        }
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "friction_in_estimate":
                if type(v) is not bool:
                    raise ConfigError(f"sensor.{f.name}", v, "must be true or false")
                continue
            hi = limits[f.name]
            if type(v) not in (int, float) or not (0.0 <= v <= hi and math.isfinite(v)):
                raise ConfigError(f"sensor.{f.name}", v, f"must be a number within [0, {hi}]")


@dataclass(frozen=True)
class Scene:
    """Everything the simulator needs to build the cell."""

    name: str = "table3"
    arms: tuple[ArmMount, ...] = (
        ArmMount("left", (0.0, 0.30, 0.0)),
        ArmMount("right", (0.0, -0.30, 0.0)),
    )
    board: Board = field(default_factory=Board)
    fixtures: tuple[Fixture, ...] = (
        Fixture("P1", "U1", (0.52, 0.165), dz_m=-0.010),
        # C clips open in different directions (the paper's C1..C3 differ so).
        Fixture("P2", "C1", (0.56, 0.055), yaw_deg=-100.0, dz_m=0.005),
        Fixture("P3", "C3", (0.52, -0.055), yaw_deg=-80.0, dz_m=0.005),
        Fixture("P4", "C3", (0.56, -0.165), dz_m=0.0),
    )
    cable: CableSetup = field(default_factory=CableSetup)
    sensor: SensorModel = field(default_factory=SensorModel)
    timestep_s: float = 0.001
    control_period_s: float = 0.001

    def __post_init__(self) -> None:
        names = [f.name for f in self.fixtures]
        if len(set(names)) != len(names):
            raise ConfigError("fixtures", names, "must be unique fixture names")
        if not self.fixtures:
            raise ConfigError("fixtures", names, "must be at least one fixture")
        if self.cable.start_fixture not in names:
            raise ConfigError("cable.start_fixture", self.cable.start_fixture, f"must be one of {names}")
        if [a.name for a in self.arms] != ["left", "right"]:
            raise ConfigError("arms", [a.name for a in self.arms], "must be exactly ['left', 'right']")
        if not 0.0002 <= self.timestep_s <= 0.002:
            raise ConfigError("timestep_s", self.timestep_s, "must be within [0.0002, 0.002] s")
        ratio = self.control_period_s / self.timestep_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(
                "control_period_s",
                self.control_period_s,
                f"must be a whole multiple of timestep_s = {self.timestep_s}",
            )

    def fixture(self, name: str) -> Fixture:
        for f in self.fixtures:
            if f.name == name:
                return f
        raise ConfigError("fixture", name, f"must be one of {[f.name for f in self.fixtures]}")

    def design_frame(self, name: str) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        """Fixture ``name``'s object frame as designed: throat centre on a flat board
        (δz = 0, what vision and the commanders know) and orientation (w, x, y, z)."""
        f = self.fixture(name)
        z = self.board.top_z_m + f.spec.opening_height_m
        half = f.yaw_rad / 2
        return (f.xy_m[0], f.xy_m[1], z), (math.cos(half), 0.0, 0.0, math.sin(half))

    def at_fixture(self, name: str) -> Scene:
        """This scene for one-fixture runs: the cable starts at ``name`` and is the held segment only.

        (A whole cable's tail would lie across the other fixtures.)
        """
        self.fixture(name)  # raises on an unknown name
        c = self.cable
        return replace(
            self,
            cable=replace(c, length_m=c.span_m, segments=round(c.span_m / c.spacing_m), start_fixture=name),
        )

    @property
    def substeps(self) -> int:
        return round(self.control_period_s / self.timestep_s)


def _build(cls: type, table: dict[str, Any], where: str) -> Any:
    """Instantiate dataclass ``cls`` from a TOML table, rejecting unknown keys."""
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(table) - known)
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}", table[unknown[0]], f"must be a key among {sorted(known)}")
    kwargs = {}
    for k, v in table.items():
        kwargs[k] = tuple(v) if isinstance(v, list) else v
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(where, table, f"must match the fields of {cls.__name__}: {exc}") from None


def load_scene(path: str | Path | None = None) -> Scene:
    """Load a scene TOML file; ``None`` gives the built-in default (Table III).

    Raises:
        ConfigError: the file is missing, not TOML, or holds a bad value.
    """
    if path is None:
        return Scene()
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError("scene", str(p), "must be an existing TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("scene", str(p), f"must be valid TOML ({exc})") from None
    return scene_from_dict(raw, name=p.stem)


def scene_from_dict(raw: dict[str, Any], *, name: str = "custom") -> Scene:
    """Build a Scene from a parsed TOML mapping, on top of the defaults."""
    base = Scene()
    known = {
        "name",
        "arms",
        "board",
        "fixtures",
        "cable",
        "sensor",
        "timestep_s",
        "control_period_s",
        "clips",
    }
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ConfigError(unknown[0], raw[unknown[0]], f"must be a top-level key among {sorted(known)}")
    kw: dict[str, Any] = {"name": raw.get("name", name)}
    if "arms" in raw:
        kw["arms"] = tuple(_build(ArmMount, {"name": n, **t}, f"arms.{n}") for n, t in raw["arms"].items())
    if "board" in raw:
        kw["board"] = _build(Board, raw["board"], "board")
    catalogue = clip_catalogue(raw.get("clips", {}))
    if "fixtures" in raw:
        kw["fixtures"] = tuple(
            _fixture(t, f"fixtures[{i}]", catalogue) for i, t in enumerate(raw["fixtures"])
        )
    elif "clips" in raw:
        kw["fixtures"] = tuple(replace(f, spec=catalogue[f.clip]) for f in base.fixtures)
    if "cable" in raw:
        kw["cable"] = _build(CableSetup, raw["cable"], "cable")
    if "sensor" in raw:
        kw["sensor"] = _build(SensorModel, raw["sensor"], "sensor")
    for k in ("timestep_s", "control_period_s"):
        if k in raw:
            if type(raw[k]) not in (int, float):
                raise ConfigError(k, raw[k], "must be a number of seconds")
            kw[k] = float(raw[k])
    return replace(base, **kw)


def _fixture(table: dict[str, Any], where: str, catalogue: dict[str, ClipSpec]) -> Fixture:
    """A fixture from its TOML table, its clip looked up in the scene's catalogue."""
    if not isinstance(table, dict):
        raise ConfigError(where, table, "must be a table")
    name = table.get("clip")
    if name not in catalogue:
        raise ConfigError(f"{where}.clip", name, f"must be one of {sorted(catalogue)}")
    return _build(Fixture, {**table, "spec": catalogue[name]}, where)


def clip_catalogue(tables: Any) -> dict[str, ClipSpec]:
    """The built-in catalogue with a scene file's ``[clips.<name>]`` tables applied.

    A table named after a catalogue clip overrides the keys it gives; any other
    name is a new clip, built on ``base`` (a catalogue name) if given, else from
    every key a ``ClipSpec`` needs. Values are checked as the catalogue's are.
    """
    if not isinstance(tables, dict):
        raise ConfigError("clips", tables, "must be a table of [clips.<name>] tables")
    out = dict(CLIP_CATALOGUE)
    known = {f.name for f in fields(ClipSpec)} - {"name"}
    for name, table in tables.items():
        where = f"clips.{name}"
        if not isinstance(table, dict):
            raise ConfigError(where, table, "must be a table of clip keys")
        table = dict(table)
        base_name = table.pop("base", name if name in out else None)
        unknown = sorted(set(table) - known)
        if unknown:
            raise ConfigError(
                f"{where}.{unknown[0]}", table[unknown[0]], f"must be a key among {sorted(known | {'base'})}"
            )
        for k, v in table.items():
            if k != "kind" and (type(v) not in (int, float) or isinstance(v, bool)):
                raise ConfigError(f"{where}.{k}", v, "must be a number")
        if base_name is not None and base_name not in out:
            raise ConfigError(f"{where}.base", base_name, f"must be one of {sorted(out)}")
        try:
            if base_name is not None:
                out[name] = replace(out[base_name], name=name, **table)
            else:
                out[name] = ClipSpec(name=name, **table)
        except ConfigError as exc:
            raise ConfigError(f"{where}.{exc.name}", exc.value, exc.valid) from None
        except TypeError as exc:
            raise ConfigError(where, table, f"must give every key of a new clip or a base: {exc}") from None
    return out


# --------------------------------------------------------------------------- writer


def _toml_value(where: str, v: Any) -> str:
    """One TOML value: floats by ``repr`` (the shortest text that reads back as the same double)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ConfigError(where, v, "must be finite to be written as TOML")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_toml_value(f"{where}[{i}]", x) for i, x in enumerate(v)) + "]"
    raise ConfigError(where, v, "must be a bool, number, string or sequence of them")


def _toml_table(header: str, obj: Any, skip: tuple[str, ...] = ()) -> list[str]:
    where = header.strip("[]")
    lines = [header]
    for f in fields(obj):
        if f.name not in skip:
            lines.append(f"{f.name} = {_toml_value(f'{where}.{f.name}', getattr(obj, f.name))}")
    return lines


def scene_to_toml(scene: Scene) -> str:
    """``scene`` as a scene file: every key written, so ``scene_from_dict`` builds an equal ``Scene``.

    A fixture whose clip is not the catalogue's entry of its name gets a
    ``[clips.<name>]`` table with every key of its spec.

    Raises:
        ConfigError: two fixtures name one clip with different specs (a scene
            file's clips are known by name), or a value TOML cannot hold.
    """
    clips: dict[str, ClipSpec] = {}
    for f in scene.fixtures:
        seen = clips.setdefault(f.clip, f.spec)
        if seen != f.spec:
            raise ConfigError(f"fixtures.{f.name}.spec", f.spec, f"must equal the other {f.clip!r} fixtures'")
    lines = [f"name = {_toml_value('name', scene.name)}"]
    lines += [f"timestep_s = {_toml_value('timestep_s', scene.timestep_s)}"]
    lines += [f"control_period_s = {_toml_value('control_period_s', scene.control_period_s)}", ""]
    for arm in scene.arms:
        lines += _toml_table(f"[arms.{arm.name}]", arm, skip=("name",)) + [""]
    lines += _toml_table("[board]", scene.board) + [""]
    for f in scene.fixtures:
        lines += _toml_table("[[fixtures]]", f, skip=("spec",)) + [""]
    lines += _toml_table("[cable]", scene.cable) + [""]
    lines += _toml_table("[sensor]", scene.sensor) + [""]
    for name, spec in clips.items():
        if CLIP_CATALOGUE.get(name) != spec:
            lines += _toml_table(f"[clips.{name}]", spec, skip=("name",)) + [""]
    return "\n".join(lines)
