"""The MuJoCo world of the cell and its named getters: arms, cable, clips, ground truth.

``Cell`` compiles the scene into one MjModel (``sim.model``: two Panda arms, a
harness board with clip fixtures, a 1D flex cable held by both hands with
``connect`` equalities), places the hands on the cable ends by inverse kinematics, and
exposes what a Franka's 1 kHz loop would see: joint state, EE pose and twist,
Jacobian, the gravity/Coriolis torques, and the external wrench *estimated from
joint torques* with noise and a model error under acceleration. The clips'
ground truth (evaluation only) is ``sim.truth``'s.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np

from sim import panda
from sim.model import FixtureFrame, cell_spec, yaw_matrix
from sim.scene import Fixture, Scene
from sim.sensor import WrenchEstimator
from sim.truth import ClipContacts, ClipProbe, ClipTruth

# Grasp: the cable's first two vertices at each end are held, so the hand
# holds the end tangent as a real gripper does.
GRASP_VERTICES = 2
# The follower's gripper closes on the cable only if a vertex is this near its TCP.
GRASP_CAPTURE_M = 0.02
# TCP orientation in the object frame: x along the cable, z pointing down.
R_OBJ_TCP = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
IK_TOLERANCE_M = 1e-5
# Share of the identified joint friction that the robot's own model
# compensates; the rest stays as residual friction in the simulated joints.
FRICTION_COMPENSATION = 0.9
# Constraint rows that are the arm's own (friction, joint limits): the torque
# sensors see them, but the robot's model does not count them as external.
_INTERNAL_CONSTRAINTS = (
    int(mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF),
    int(mujoco.mjtConstraint.mjCNSTR_FRICTION_TENDON),
    int(mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT),
    int(mujoco.mjtConstraint.mjCNSTR_LIMIT_TENDON),
)
_INTERNAL_LO, _INTERNAL_HI = min(_INTERNAL_CONSTRAINTS), max(_INTERNAL_CONSTRAINTS)
_FRICTION_DOF = int(mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF)
assert set(range(_INTERNAL_LO, _INTERNAL_HI + 1)) == set(_INTERNAL_CONSTRAINTS)


class ArmKinematics(NamedTuple):
    """One arm's state after a step, computed once and shared by its users.

    The same fields with a first axis over the arms are every arm's at once
    (``Cell.kinematics_all``). A NamedTuple rather than a dataclass: three are
    built per 1 kHz tick.
    """

    q: np.ndarray  # (7,) [rad]
    dq: np.ndarray  # (7,) [rad/s]
    pos_m: np.ndarray  # (3,) TCP position, world
    rot: np.ndarray  # (3, 3) TCP orientation, world
    jac: np.ndarray  # (6, 7) TCP Jacobian [linear; angular], world
    jac_pinv_t: np.ndarray  # (6, 7) (J J^T + eps I)^-1 J, the transposed right pseudo-inverse
    twist: np.ndarray  # (6,) TCP twist, world
    bias: np.ndarray  # (7,) gravity + Coriolis torques [Nm]


# Sensor noise is drawn this many ticks at a time (same seed, same sequence).
NOISE_BLOCK = 1000
# Regularises (J J^T)^-1 near singular postures [m^2].
JJT_EPS = 1e-8
_EPS_I6 = JJT_EPS * np.eye(6)


class _Arm:
    """Index bookkeeping for one arm, resolved by name once."""

    def __init__(self, model: mujoco.MjModel, arm: panda.PandaArm, name: str) -> None:
        self.name = name
        self.spec = arm
        self.qpos = np.array([model.joint(j).qposadr[0] for j in arm.joint_names])
        self.dof = np.array([model.joint(j).dofadr[0] for j in arm.joint_names])
        self.act = np.array([model.actuator(a).id for a in arm.actuator_names])
        self.site = model.site(arm.tcp_site).id
        self.grasp_body = model.body(arm.grasp_body).id
        self.eqs = [model.equality(f"{name}_grasp_{i}").id for i in range(GRASP_VERTICES)]
        self.tau_max = model.actuator_ctrlrange[self.act, 1].copy()


class Cell:
    """The simulated dual-arm cell.

    Args:
        scene: what to build.
        seed: seeds the sensor-noise generator; equal seeds give equal rollouts.
        robot_seed: seeds the robots' fixed estimate errors (torque sensor
            offsets, model error: ``sim.sensor``); default ``seed``. Trials of
            one pair of robots share it.
    """

    def __init__(self, scene: Scene, *, seed: int = 0, robot_seed: int | None = None) -> None:
        self.scene = scene
        self.rng = np.random.default_rng(seed)
        self.frames = {f.name: self._frame(f) for f in scene.fixtures}
        arms = {
            a.name: panda.PandaArm(f"{a.name}_", a.base_xyz_m, math.radians(a.base_yaw_deg))
            for a in scene.arms
        }
        grasps = {n: self._held_vertices(n, self._start_vertex(n)) for n in ("left", "right")}
        self.model = cell_spec(scene, self.frames, arms, grasps).compile()
        self.data = mujoco.MjData(self.model)
        self.arms = {n: _Arm(self.model, a, n) for n, a in arms.items()}
        for a in self.arms.values():
            self.model.dof_frictionloss[a.dof] *= 1.0 - FRICTION_COMPENSATION
        self.nvert = scene.cable.segments + 1
        self.vert_bodies = np.array([self.model.body(f"cable_{i}").id for i in range(self.nvert)])
        self._clips = ClipProbe(
            self.model, self.data, list(self.frames.values()), scene.cable.cable.radius_m, self.vert_bodies
        )
        self.clip_names = self._clips.clip_names
        self.geom_clip, self.geom_part, self.clip_body = (
            self._clips.geom_clip,
            self._clips.geom_part,
            self._clips.clip_body,
        )
        self._init_kinematics()
        sensor = scene.sensor
        self._noise_sigma = np.array([sensor.force_noise_n] * 3 + [sensor.torque_noise_nm] * 3)
        self._noise_block = np.zeros((0, 6))
        self._noise_next = 0
        self._tick = 0
        self._kin: dict[str, ArmKinematics] = {}
        self._kin_at = -1  # the _kin_stamp self._kin was computed at
        self._kin_stamp = 0
        self._external_tick = -1
        self._external = np.zeros(self.model.nv)
        self._friction = np.zeros(self.model.nv)
        # The robot's fixed errors come from their own stream: the noise sequence of a seed stays as it was.
        self._sensor = WrenchEstimator(
            sensor,
            len(self.arms),
            scene.control_period_s,
            np.random.default_rng([seed if robot_seed is None else robot_seed, 1]),
        )
        self._wrench_tick = -1
        self._wrench = np.zeros((len(self.arms), 6))
        self._place_hands_on_cable()

    # ------------------------------------------------------------------ build
    def _frame(self, f: Fixture) -> FixtureFrame:
        b = self.scene.board
        z = b.top_z_m + f.spec.opening_height_m + f.dz_m
        return FixtureFrame(f, np.array([f.xy_m[0], f.xy_m[1], z]), yaw_matrix(f.yaw_rad))

    def _start_vertex(self, arm: str) -> int:
        """The vertex ``arm`` holds at the start: the master its end, the follower span_m from it."""
        c = self.scene.cable
        n = c.segments
        k = round(c.span_m / c.spacing_m)
        if arm == c.master:
            return n if arm == "right" else 0
        return n - k if c.master == "right" else k

    def _held_vertices(self, arm: str, v: int) -> tuple[int, ...]:
        """The GRASP_VERTICES vertices a hand at vertex ``v`` holds: v and the next towards the master."""
        c = self.scene.cable
        step = 1 if c.master == "right" else -1
        if arm == c.master:
            step = -step  # the master's end: inwards
        vs = [v + i * step for i in range(GRASP_VERTICES)]
        if not all(0 <= x <= c.segments for x in vs):
            vs = [v - i * step for i in range(GRASP_VERTICES)]
        return tuple(vs)

    def _place_hands_on_cable(self) -> None:
        """Solve IK so each TCP sits on its cable end, then bind the grasps there."""
        m, d = self.model, self.data
        for arm in self.arms.values():
            d.qpos[arm.qpos] = panda.Q_READY
        mujoco.mj_kinematics(m, d)
        start = self.frames[self.scene.cable.start_fixture]
        r_tcp = start.rot @ R_OBJ_TCP
        for name in self.arms:
            target = d.xpos[self.vert_bodies[self._start_vertex(name)]].copy()
            self.solve_ik_seeded(name, target, r_tcp)
        mujoco.mj_forward(m, d)
        for arm in self.arms.values():
            self.bind_grasp(arm.name)
        mujoco.mj_forward(m, d)
        self._kin_stamp += 1

    # -------------------------------------------------------------- kinematics
    def solve_ik(self, arm_name: str, pos: np.ndarray, rot: np.ndarray, iters: int = 200) -> float:
        """Damped least-squares IK of one arm's TCP onto (pos, rot); returns the error [m]."""
        m, d = self.model, self.data
        arm = self.arms[arm_name]
        lo = m.jnt_range[[m.joint(j).id for j in arm.spec.joint_names], 0]
        hi = m.jnt_range[[m.joint(j).id for j in arm.spec.joint_names], 1]
        jp = np.zeros((3, m.nv))
        jr = np.zeros((3, m.nv))
        err = np.inf
        for _ in range(iters):
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            p = d.site_xpos[arm.site]
            r = d.site_xmat[arm.site].reshape(3, 3)
            e = np.concatenate([pos - p, 0.5 * _rot_err(r, rot)])
            err = float(np.linalg.norm(e[:3]))
            if err < IK_TOLERANCE_M and np.linalg.norm(e[3:]) < 1e-4:
                break
            mujoco.mj_jacSite(m, d, jp, jr, arm.site)
            j = np.vstack([jp[:, arm.dof], jr[:, arm.dof]])
            dq = j.T @ np.linalg.solve(j @ j.T + 1e-4 * np.eye(6), e)
            d.qpos[arm.qpos] = np.clip(d.qpos[arm.qpos] + dq, lo + 1e-3, hi - 1e-3)
        return err

    def solve_ik_seeded(self, arm_name: str, pos: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """IK from a few ready-pose seeds; keeps the solution nearest the ready pose.

        The seeds turn joint 1 towards the target and joint 7 by quarter turns,
        so the solver starts in the elbow-up family a Panda works in.
        """
        arm = self.arms[arm_name]
        base = np.array(arm.spec.base_pos)
        yaw = math.atan2(pos[1] - base[1], pos[0] - base[0]) - arm.spec.base_yaw_rad
        best: tuple[float, np.ndarray] | None = None
        # A parallel gripper holds the cable equally well turned half a turn
        # about its z axis: try both grasps.
        flip = np.diag([-1.0, -1.0, 1.0])
        ready = np.array(panda.Q_READY)
        for r_goal in (rot, rot @ flip):
            for q7 in (ready[6], ready[6] - math.pi / 2, ready[6] + math.pi / 2):
                seed = ready.copy()
                seed[0], seed[6] = yaw, q7
                self.data.qpos[arm.qpos] = seed
                err = self.solve_ik(arm_name, pos, r_goal)
                q = self.data.qpos[arm.qpos].copy()
                # Prefer postures near the ready pose and far from the limits.
                cost = float(np.sum((q - seed) ** 2) + np.sum(1.0 / (self._limit_margin(arm, q) + 1e-3)))
                cost += 1e6 if err > 1e-4 else 0.0
                if best is None or cost < best[0]:
                    best = (cost, q)
        assert best is not None
        self.data.qpos[arm.qpos] = best[1]
        mujoco.mj_kinematics(self.model, self.data)
        return best[1]

    def _limit_margin(self, arm: _Arm, q: np.ndarray) -> np.ndarray:
        r = self.model.jnt_range[[self.model.joint(j).id for j in arm.spec.joint_names]]
        return np.minimum(q - r[:, 0], r[:, 1] - q)

    def bind_grasp(self, arm_name: str) -> bool:
        """Close the gripper: hold the cable where it is now, relative to the hand.

        The master holds its cable end (wherever the hand is: the end never
        leaves it). The follower takes the cable vertex nearest its TCP and the
        next one towards the master, if that vertex is within
        ``GRASP_CAPTURE_M``; otherwise nothing is grasped and False returned.
        """
        m, d = self.model, self.data
        arm = self.arms[arm_name]
        g = arm.grasp_body
        if arm_name == self.scene.cable.master:
            held = self._held_vertices(arm_name, self._start_vertex(arm_name))
        else:
            tcp = d.site_xpos[arm.site]
            dist = np.linalg.norm(d.xpos[self.vert_bodies] - tcp, axis=1)
            nearest = int(np.argmin(dist))
            if dist[nearest] > GRASP_CAPTURE_M:
                return False
            held = self._held_vertices(arm_name, nearest)
        for eq, vi in zip(arm.eqs, held, strict=True):
            v = int(self.vert_bodies[vi])
            m.eq_obj1id[eq] = v
            # connect: anchor 1 is in the vertex body, anchor 2 in the grasp body.
            rel = d.xmat[g].reshape(3, 3).T @ (d.xpos[v] - d.xpos[g])
            m.eq_data[eq, 0:3] = 0.0
            m.eq_data[eq, 3:6] = rel
            d.eq_active[eq] = 1
        return True

    def release_grasp(self, arm_name: str) -> None:
        for eq in self.arms[arm_name].eqs:
            self.data.eq_active[eq] = 0

    def grasping(self, arm_name: str) -> bool:
        return bool(self.data.eq_active[self.arms[arm_name].eqs[0]])

    # ------------------------------------------------------------ arm getters
    def q(self, arm: str) -> np.ndarray:
        return self.data.qpos[self.arms[arm].qpos].copy()

    def dq(self, arm: str) -> np.ndarray:
        return self.data.qvel[self.arms[arm].dof].copy()

    def ee_pose(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        """TCP position (3,) and orientation (3, 3), world."""
        s = self.arms[arm].site
        return self.data.site_xpos[s].copy(), self.data.site_xmat[s].reshape(3, 3).copy()

    def _init_kinematics(self) -> None:
        """Index tables for :meth:`kinematics`, which computes every arm at once."""
        arms = list(self.arms.values())
        nv = self.model.nv
        self._jac_full = np.zeros((len(arms), 6, nv))  # every arm's site Jacobian, all dofs
        # Flat indices of each arm's own columns in _jac_full: one gather for all arms.
        rows = np.arange(6)[None, :, None]
        self._jac_cols = (np.arange(len(arms))[:, None, None] * 6 + rows) * nv + np.stack(
            [a.dof for a in arms]
        )[:, None, :]
        self._qpos_idx = np.stack([a.qpos for a in arms])
        self._dof_idx = np.stack([a.dof for a in arms])
        self._sites = np.array([a.site for a in arms])
        self._act_idx = np.stack([a.act for a in arms])
        self._tau_max = np.stack([a.tau_max for a in arms])
        self._prev_vel = np.zeros((len(arms), 3))
        self._acc = np.zeros((len(arms), 3))

    def kinematics(self, arm: str) -> ArmKinematics:
        """The arm's kinematics at the current state (cached until the next step).

        The first call after a step computes every arm in one pass: the
        per-call cost of numpy on 6x7 matrices, not the arithmetic, is what a
        1 kHz tick pays, so the arms share each call.
        """
        if self._kin_at != self._kin_stamp:
            self._compute_kinematics()
        return self._kin[arm]

    def kinematics_all(self) -> ArmKinematics:
        """Every arm's kinematics stacked along a first axis, in ``arms`` order (cached)."""
        if self._kin_at != self._kin_stamp:
            self._compute_kinematics()
        return self._kin_all

    def _compute_kinematics(self) -> None:
        m, d = self.model, self.data
        full = self._jac_full
        for i, a in enumerate(self.arms.values()):
            mujoco.mj_jacSite(m, d, full[i, :3], full[i, 3:], a.site)
        jac = full.reshape(-1)[self._jac_cols]  # (arms, 6, 7), a copy
        dq = d.qvel[self._dof_idx]  # fancy indexing: copies, as are q and bias
        jac_pinv_t = np.linalg.solve(jac @ jac.transpose(0, 2, 1) + _EPS_I6, jac)
        twist = (jac @ dq[:, :, None])[:, :, 0]
        q = d.qpos[self._qpos_idx]
        bias = d.qfrc_bias[self._dof_idx]
        pos = d.site_xpos[self._sites]
        rot = d.site_xmat[self._sites].reshape(-1, 3, 3)
        self._kin_all = ArmKinematics(q, dq, pos, rot, jac, jac_pinv_t, twist, bias)
        self._kin = {
            name: ArmKinematics(q[i], dq[i], pos[i], rot[i], jac[i], jac_pinv_t[i], twist[i], bias[i])
            for i, name in enumerate(self.arms)
        }
        self._kin_at = self._kin_stamp

    def measured_torques(self) -> np.ndarray:
        """``tau_J`` of every arm (arms, 7) [Nm]: what the joint torque sensors read."""
        return self.data.actuator_force[self._act_idx]

    def _noise(self, rows: int) -> np.ndarray:
        """The next ``rows`` (rows, 6) sensor-noise samples; drawn in blocks (one RNG call per block)."""
        if self._noise_next + rows > len(self._noise_block):
            self._noise_block = self.rng.normal(0.0, 1.0, (NOISE_BLOCK, 6)) * self._noise_sigma
            self._noise_next = 0
        out = self._noise_block[self._noise_next : self._noise_next + rows]
        self._noise_next += rows
        return out

    def external_wrenches(self) -> np.ndarray:
        """``O_F_ext_hat_K`` of every arm (arms, 6): the wrench each exerts on its environment.

        The true external joint torques are what the constraints (grasp,
        contacts) apply to the arm; ``sim.sensor.WrenchEstimator`` turns them
        into the robot's estimate, with its offsets, model errors, friction,
        filter, latency and noise (``scene.sensor``). One estimate per tick:
        later calls in the same tick return the same array.
        """
        if self._wrench_tick == self._tick:
            return self._wrench
        kin = self.kinematics_all()
        self._constraint_torques()
        self._wrench = self._sensor.estimate(
            self._external[self._dof_idx],
            kin.bias,
            self._friction[self._dof_idx],
            kin.jac_pinv_t,
            self._acc,
            self._noise(len(self.arms)),
        )
        self._wrench_tick = self._tick
        return self._wrench

    def _constraint_torques(self) -> None:
        """This step's generalized forces (nv,) of the external rows (grasp and
        contacts: ``_external``) and of the joints' friction rows (``_friction``).

        ``qfrc_constraint`` split by row type: ``J_efc^T f_efc`` over each set;
        joint-limit rows belong to neither.
        """
        m, d = self.model, self.data
        if self._external_tick == self._tick:
            return
        n = d.nefc
        if n:
            f = d.efc_force[:n].copy()
            t = d.efc_type[:n]
            internal = (t >= _INTERNAL_LO) & (t <= _INTERNAL_HI)
            friction = np.where(t == _FRICTION_DOF, f, 0.0)
            f[internal] = 0.0
            mujoco.mj_mulJacTVec(m, d, self._external, f)
            mujoco.mj_mulJacTVec(m, d, self._friction, friction)
        else:
            self._external[:] = 0.0
            self._friction[:] = 0.0
        self._external_tick = self._tick

    # ----------------------------------------------------------------- stepping
    def apply_torques(self, tau: np.ndarray) -> list[bool]:
        """Write every arm's joint torques (arms, 7); per arm, False if they had to be changed.

        Non-finite torques never reach the physics (that arm gets zero plus
        gravity compensation); finite ones are clipped to the joint limits.
        """
        ok = [True] * len(tau)
        if not math.isfinite(float(tau.sum())):
            bad = ~np.isfinite(tau).all(axis=1)
            tau = np.where(bad[:, None], self.data.qfrc_bias[self._dof_idx], tau)
            ok = (~bad).tolist()
        over = (np.abs(tau) > self._tau_max).any(axis=1)
        if over.any():
            tau = np.clip(tau, -self._tau_max, self._tau_max)
            ok = (np.array(ok) & ~over).tolist()
        self.data.ctrl[self._act_idx] = tau
        return ok

    def step(self) -> None:
        """Advance one control period (``scene.substeps`` physics steps)."""
        for _ in range(self.scene.substeps):
            mujoco.mj_step(self.model, self.data)
        self._tick += 1
        self._kin_stamp += 1
        self._compute_kinematics()
        v = self._kin_all.twist[:, :3]
        self._acc = (v - self._prev_vel) / self.scene.control_period_s
        self._prev_vel = v

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    # ------------------------------------------------------------ ground truth
    def cable_points(self) -> np.ndarray:
        """(N+1, 3) cable vertex positions, world, ordered from the left hand."""
        return self.data.xpos[self.vert_bodies].copy()

    def clip_truth(self) -> ClipTruth:
        """Per clip: opening touched, cable in the pocket, rear wall pressed (physics)."""
        return self._clips.clip_contacts().with_pocket(self._clips.in_pocket())

    def clip_contacts(self) -> ClipContacts:
        """Per clip, this step's cable contacts and their force (``sim.truth.ClipProbe``)."""
        return self._clips.clip_contacts()

    def in_pocket(self) -> np.ndarray:
        """Per clip, whether the cable's centre line is inside its pocket now (bool)."""
        return self._clips.in_pocket()


def _rot_err(r: np.ndarray, r_d: np.ndarray) -> np.ndarray:
    """Small-angle rotation error from r to r_d (world), (3,)."""
    e = r_d @ r.T
    return np.array([e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]])
