"""The view's pure part: ClipFix messages in, rerun entities out (what to draw, where, at which sim time).

No bus, no sink, no wall clock: :class:`ViewModel` turns each decoded message
into :class:`Logged` entities (one rerun archetype at one entity path and sim
time) or :class:`Series` (a plot's samples as columns), and the process
(``services.view.node``) hands them to a rerun recording. Every entity is placed on
the ``sim_time`` timeline, the messages' own ``stamp_ns``, so a live view and
its saved file show the same run on the same axis.

Entity paths (rerun's, ``/``-separated)::

    world/board, world/clips/<fixture>          static: the scene's board and clips (true δz)
    world/arms/<arm>/base                       static: the arm's base
    world/arms/<arm>/links, .../joints          the chain base -> links 1..7 -> flange -> TCP (FK of q_rad)
    world/arms/<arm>/hand                       O_T_EE as a transform, with its axes
    world/arms/<arm>/force                      O_F_ext_hat_K's force as an arrow from the TCP
    world/cable/sim, world/cable/vision         the true and the vision stub's cable
    plots/forces/{f_c,f_push}                   [N]
    plots/rho/{rho_e,rho_c,mu,upper,lower}      [-]; upper/lower = mu ± Z sigma (the CCI band)
    plots/states/<detector>                     0/1, stacked: detector i drawn at state + 1.5 i
    plots/markers/{zeta/<detector>,mp,truth}    points at each event on the plots
    events/{zeta,mp,truth}                      text log: every ζ transition, MP change, true clip event

rerun is imported for its archetypes only (building one sends nothing).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import rerun as rr

from common.wire.vocabulary import DETECTOR_NAMES as DETECTORS
from services.core.estimator import EstimatorConfig
from sim import panda
from sim.clips import FINGER_THICKNESS_M, FLARE_LENGTH_Y_M, REAR_WALL_THICKNESS_M
from sim.scene import Scene

if TYPE_CHECKING:  # the messages module loads msgpack; a pure core takes the types only
    from common.wire.messages import (
        ArmState,
        CableShape,
        ClipTruth,
        ContactEvent,
        Indicators,
        Message,
        MPContext,
    )

Z_BAND = EstimatorConfig().Z  # the estimator's z-score (2.807): the band is mu ± Z sigma
STATE_STACK = 1.5  # detector i's state is drawn at state + STATE_STACK * i, so no line hides another
FORCE_ARROW_M_PER_N = 0.005  # arrow length per newton: 20 N is a 10 cm arrow [m/N]
HAND_AXES_M = 0.05  # length of the drawn hand axes [m]
TIMELINE = "sim_time"
# the booleans of ClipTruth that make a true clip event when they change, and how each reads
TRUTH_FLAGS: tuple[tuple[str, str, str], ...] = (
    ("touching_opening", "cable touches the opening", "cable leaves the opening"),
    ("touching_base", "cable blocked at the base", "cable off the base"),
    ("in_pocket", "cable enters the pocket", "cable leaves the pocket"),
    ("at_rear_wall", "cable at the rear wall", "cable off the rear wall"),
)

_ARM_COLORS = {"left": (70, 130, 230), "right": (230, 120, 40)}
_OTHER_ARM = (160, 160, 160)
_FORCE_COLOR = (220, 30, 30)
_SIM_CABLE = (30, 170, 60)
_VISION_CABLE = (200, 60, 200)
_CLIP_COLOR = (120, 120, 120)
_BOARD_COLOR = (200, 190, 160)
_SERIES: dict[str, tuple[str, tuple[int, int, int]]] = {
    "plots/forces/f_c": ("f_c [N]", (220, 30, 30)),
    "plots/forces/f_push": ("f_push [N]", (40, 90, 220)),
    "plots/rho/rho_e": ("ρ_e", (40, 160, 60)),
    "plots/rho/rho_c": ("ρ_c", (220, 30, 30)),
    "plots/rho/mu": ("μ", (90, 90, 90)),
    "plots/rho/upper": (f"μ + {Z_BAND:g}σ", (160, 160, 160)),
    "plots/rho/lower": (f"μ - {Z_BAND:g}σ", (160, 160, 160)),
    **{
        f"plots/states/{d}": (f"{d} (+{STATE_STACK * i:g})", c)
        for i, (d, c) in enumerate(
            zip(DETECTORS, ((220, 30, 30), (40, 90, 220), (40, 160, 60), (150, 60, 200)), strict=True)
        )
    },
}
_MARKERS: dict[str, tuple[str, tuple[int, int, int]]] = {
    **{f"plots/markers/zeta/{d}": (f"ζ {d}", (0, 0, 0)) for d in DETECTORS},
    "plots/markers/mp": ("MP change", (40, 90, 220)),
    "plots/markers/truth": ("true clip event", (30, 170, 60)),
}


@dataclass(frozen=True)
class Logged:
    """One rerun archetype at one entity path; ``stamp_ns`` its sim time, None: static (timeless)."""

    path: str
    entity: Any  # a rerun archetype (rr.Points3D, rr.TextLog, ...)
    stamp_ns: int | None


@dataclass(frozen=True)
class Series:
    """Samples of one plot as columns: sim times ``(n,)`` [ns] and values ``(n,)``."""

    path: str
    stamp_ns: np.ndarray
    values: np.ndarray


def _quat_z_xyzw(yaw_rad: float) -> list[float]:
    return [0.0, 0.0, math.sin(yaw_rad / 2), math.cos(yaw_rad / 2)]


def _rot_z(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def arm_chain(base_xyz_m: tuple[float, float, float], base_yaw_rad: float, q_rad: np.ndarray) -> np.ndarray:
    """The arm's drawn chain in the world, (10, 3) [m]: base, links 1..7, flange, TCP.

    Forward kinematics of ``sim.panda`` (Franka's DH table, the hand's F_T_EE),
    the arm's base placed as the scene mounts it.
    """
    base = np.eye(4)
    base[:3, :3] = _rot_z(base_yaw_rad)
    base[:3, 3] = base_xyz_m
    frames = base @ panda.link_frames(q_rad)  # (8, 4, 4): links 1..7, flange
    tcp = frames[-1] @ panda.flange_to_ee()
    return np.vstack([base[:3, 3], frames[:, :3, 3], tcp[:3, 3]])


def clip_box(scene: Scene, fixture: str) -> tuple[np.ndarray, np.ndarray, float]:
    """Fixture ``fixture``'s clip as a box in the world: centre (3,) [m], half sizes (3,) [m], yaw [rad].

    Where the clip really is: its throat at the board's top plus the opening
    height plus the fixture's δz (which the supervisor cannot see); the box
    spans the clip's width along the cable, from the flare's front to the back
    of its rear wall along the insertion axis, and from the board to its top.
    """
    f = scene.fixture(fixture)
    s = f.spec
    throat = np.array([f.xy_m[0], f.xy_m[1], scene.board.top_z_m + s.opening_height_m + f.dz_m])
    y0, y1 = -FLARE_LENGTH_Y_M, s.rear_wall_y_m + REAR_WALL_THICKNESS_M
    z0, z1 = -(s.opening_height_m + f.dz_m), s.top_z_m + FINGER_THICKNESS_M
    local = np.array([0.0, (y0 + y1) / 2, (z0 + z1) / 2])
    half = np.array([s.half_width_m, (y1 - y0) / 2, (z1 - z0) / 2])
    return throat + _rot_z(f.yaw_rad) @ local, half, f.yaw_rad


@dataclass
class ViewModel:
    """What the view has seen so far, and the entities each new message adds.

    Args:
        scene: the cell's scene (board, clips, arm mounts), as the sim loaded it.
        z: the band's z-score (the estimator's ``Z``).

    Attributes:
        last_mp: (mp_id, mp_name, fixture, attempt) of the last MP context, None before one.
        truth: per clip name, the last ClipTruth flags (see ``TRUTH_FLAGS``).
        markers: ζ transitions, MP changes and true clip events turned into markers.
    """

    scene: Scene
    z: float = Z_BAND
    last_mp: tuple[int, str, str, int] | None = None
    truth: dict[str, tuple[bool, ...]] = field(default_factory=dict)
    markers: int = 0
    _last_f_c: float = 0.0

    def static(self) -> list[Logged]:
        """The timeless part: coordinates, board, clips, arm bases, and each plot's name and colour."""
        sc = self.scene
        b = sc.board
        out = [
            Logged("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, None),
            Logged(
                "world/board",
                rr.Boxes3D(
                    centers=[[*b.center_xy_m, b.top_z_m - b.thickness_m / 2]],
                    half_sizes=[[*b.half_size_xy_m, b.thickness_m / 2]],
                    colors=[_BOARD_COLOR],
                    fill_mode="solid",
                ),
                None,
            ),
        ]
        for f in sc.fixtures:
            centre, half, yaw = clip_box(sc, f.name)
            label = f"{f.name} {f.clip} δz {f.dz_m * 1e3:+.0f} mm"
            out.append(
                Logged(
                    f"world/clips/{f.name}",
                    rr.Boxes3D(
                        centers=[centre],
                        half_sizes=[half],
                        quaternions=[rr.Quaternion(xyzw=_quat_z_xyzw(yaw))],
                        colors=[_CLIP_COLOR],
                        labels=[label],
                        fill_mode="solid",
                    ),
                    None,
                )
            )
        for a in sc.arms:
            out.append(
                Logged(
                    f"world/arms/{a.name}/base",
                    rr.Points3D([a.base_xyz_m], radii=[0.04], colors=[_ARM_COLORS.get(a.name, _OTHER_ARM)]),
                    None,
                )
            )
        for path, (name, color) in _SERIES.items():
            out.append(Logged(path, rr.SeriesLines(colors=[color], names=[name], widths=[1.5]), None))
        for path, (name, color) in _MARKERS.items():
            out.append(
                Logged(
                    path,
                    rr.SeriesPoints(colors=[color], names=[name], markers=["diamond"], marker_sizes=[4]),
                    None,
                )
            )
        return out

    # -- the 3D scene
    def arm(self, m: ArmState) -> list[Logged]:
        """The arm's links (FK of ``q_rad``), its hand pose (``O_T_EE``) and its measured force (an arrow)."""
        mount = next((a for a in self.scene.arms if a.name == m.arm), None)
        color = _ARM_COLORS.get(m.arm, _OTHER_ARM)
        pose = np.asarray(m.O_T_EE, dtype=float).reshape(4, 4, order="F")  # libfranka: column-major
        tcp = pose[:3, 3]
        root = f"world/arms/{m.arm}"
        out: list[Logged] = []
        if mount is not None:
            chain = arm_chain(mount.base_xyz_m, math.radians(mount.base_yaw_deg), np.asarray(m.q_rad))
            out.append(
                Logged(f"{root}/links", rr.LineStrips3D([chain], radii=[0.012], colors=[color]), m.stamp_ns)
            )
            out.append(
                Logged(f"{root}/joints", rr.Points3D(chain[1:-1], radii=[0.02], colors=[color]), m.stamp_ns)
            )
        out.append(
            Logged(
                f"{root}/hand",
                rr.Transform3D(translation=tcp, mat3x3=pose[:3, :3]),
                m.stamp_ns,
            )
        )
        out.append(Logged(f"{root}/hand", rr.TransformAxes3D(HAND_AXES_M), m.stamp_ns))
        force = np.asarray(m.O_F_ext_hat_K[:3], dtype=float)
        out.append(
            Logged(
                f"{root}/force",
                rr.Arrows3D(
                    origins=[tcp],
                    vectors=[force * FORCE_ARROW_M_PER_N],
                    colors=[_FORCE_COLOR],
                    radii=[0.003],
                    labels=[f"{np.linalg.norm(force):.1f} N"],
                ),
                m.stamp_ns,
            )
        )
        return out

    def shape(self, m: CableShape) -> list[Logged]:
        """The cable: the sim's true shape as a line, the vision stub's as a line and its points."""
        points = np.asarray(m.points_m, dtype=float).reshape(-1, 3)
        if m.source == "sim":
            return [
                Logged(
                    "world/cable/sim",
                    rr.LineStrips3D([points], radii=[0.004], colors=[_SIM_CABLE]),
                    m.stamp_ns,
                )
            ]
        return [
            Logged(
                "world/cable/vision",
                rr.LineStrips3D([points], radii=[0.0015], colors=[_VISION_CABLE]),
                m.stamp_ns,
            ),
            Logged(
                "world/cable/vision",
                rr.Points3D(points, radii=[0.0025], colors=[_VISION_CABLE]),
                m.stamp_ns,
            ),
        ]

    # -- the plots
    def indicators(self, batch: list[Indicators]) -> list[Series]:
        """The plots of a batch of ticks: f_c, f_push, ρ_e, ρ_c with μ ± Zσ, every detector's state.

        ρ_c, μ and the band only where ρ_c was valid (elsewhere the estimator
        reports 0, which is not a value of the ratio).
        """
        if not batch:
            return []
        t = np.array([m.stamp_ns for m in batch], dtype=np.int64)
        self._last_f_c = float(batch[-1].f_c_n)

        def col(name: str) -> np.ndarray:
            return np.array([float(getattr(m, name)) for m in batch])

        out = [
            Series("plots/forces/f_c", t, col("f_c_n")),
            Series("plots/forces/f_push", t, col("f_push_n")),
            Series("plots/rho/rho_e", t, col("rho_e")),
        ]
        valid = np.array([bool(m.rho_c_valid) for m in batch])
        if valid.any():
            mu, sigma = col("mu")[valid], col("sigma")[valid]
            out += [
                Series("plots/rho/rho_c", t[valid], col("rho_c")[valid]),
                Series("plots/rho/mu", t[valid], mu),
                Series("plots/rho/upper", t[valid], mu + self.z * sigma),
                Series("plots/rho/lower", t[valid], mu - self.z * sigma),
            ]
        for i, d in enumerate(DETECTORS):
            out.append(Series(f"plots/states/{d}", t, col(f"state_{d}") + STATE_STACK * i))
        return out

    # -- the markers
    def event(self, m: ContactEvent) -> list[Logged]:
        """A ζ transition: a text line and a point on the states plot, at the tick that showed it."""
        self.markers += 1
        zeta = [int(z) for z in m.zeta]
        verb = "contact" if m.state == 1 else "detachment"
        text = f"{m.fixture} attempt {m.attempt}: {m.detector} {verb}, ζ {zeta}"
        i = DETECTORS.index(m.detector) if m.detector in DETECTORS else 0
        return [
            Logged(
                "events/zeta", rr.TextLog(text, level="INFO" if m.detector == "cci" else "DEBUG"), m.stamp_ns
            ),
            Logged(f"plots/markers/zeta/{m.detector}", rr.Scalars([m.state + STATE_STACK * i]), m.stamp_ns),
        ]

    def context(self, m: MPContext) -> list[Logged]:
        """An MP change: a text line and a point on the force plot.

        A change is a new primitive, fixture or attempt; a new set-point of the
        same primitive (tracking sends one at 50 Hz, each with its own
        ``mp_id``) is not one.
        """
        key = (m.mp_name, m.fixture, m.attempt)
        if self.last_mp is not None and self.last_mp[1:] == key:
            return []
        self.last_mp = (m.mp_id, *key)
        self.markers += 1
        text = f"{m.fixture} attempt {m.attempt}: MP {m.mp_name} (set-point {m.mp_id})"
        return [
            Logged("events/mp", rr.TextLog(text, level="INFO"), m.stamp_ns),
            Logged("plots/markers/mp", rr.Scalars([self._last_f_c]), m.stamp_ns),
        ]

    def clip_truth(self, m: ClipTruth) -> list[Logged]:
        """True clip events: each change of a clip's truth flags, a text line and a point on the force plot.

        The first window a clip appears in sets its flags silently, except the
        ones already true (a cable that starts in a pocket says so).
        """
        out: list[Logged] = []
        for j, clip in enumerate(m.clips):
            now = tuple(bool(getattr(m, name)[j]) for name, _, _ in TRUTH_FLAGS)
            before = self.truth.get(clip, (False,) * len(TRUTH_FLAGS))
            self.truth[clip] = now
            for (_name, on, off), was, is_ in zip(TRUTH_FLAGS, before, now, strict=True):
                if was == is_:
                    continue
                self.markers += 1
                out.append(
                    Logged(
                        "events/truth", rr.TextLog(f"{clip}: {on if is_ else off}", level="INFO"), m.stamp_ns
                    )
                )
                out.append(Logged("plots/markers/truth", rr.Scalars([float(m.force_n[j])]), m.stamp_ns))
        return out

    def update(self, m: Message) -> list[Logged]:
        """The entities of one message of any kind the view draws one at a time (none for others)."""
        kind = m.KIND
        if kind == "arm_state":
            return self.arm(m)  # type: ignore[arg-type]
        if kind == "cable_shape":
            return self.shape(m)  # type: ignore[arg-type]
        if kind == "contact_event":
            return self.event(m)  # type: ignore[arg-type]
        if kind == "mp_context":
            return self.context(m)  # type: ignore[arg-type]
        if kind == "clip_truth":
            return self.clip_truth(m)  # type: ignore[arg-type]
        return []
