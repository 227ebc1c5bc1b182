"""The MuJoCo world of the cell and its named getters: arms, cable, clips, ground truth.

``Cell`` compiles the scene into one MjModel (two Panda arms, a harness board
with clip fixtures, a 1D flexcomp cable held by both hands with ``connect``
equalities), places the hands on the cable ends by inverse kinematics, and
exposes what a Franka's 1 kHz loop would see: joint state, EE pose and twist,
Jacobian, the gravity/Coriolis torques, and the external wrench *estimated from
joint torques* with noise and a model error under acceleration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from sim import panda
from sim.clips import ENV_CONAFFINITY, ENV_CONTYPE, clip_body_xml, env_default_xml
from sim.scene import Fixture, Scene

# Collision bits of the cable: it touches environment geoms only.
CABLE_CONTYPE = 4
CABLE_CONAFFINITY = 1
# Grasp: the cable's first two vertices at each end are held, so the hand
# holds the end tangent as a real gripper does.
GRASP_VERTICES = 2
# TCP orientation in the object frame: x along the cable, z pointing down.
R_OBJ_TCP = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
IK_TOLERANCE_M = 1e-5
# The pocket test counts the cable as inside once its centre line has passed
# the throat by this fraction of the radius.
POCKET_ENTRY_FRACTION = 0.5

PART_OPENING, PART_BASE, PART_REAR = 0, 1, 2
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


def yaw_matrix(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_wxyz(rot: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rot).reshape(9))
    return q


@dataclass(frozen=True)
class FixtureFrame:
    """A fixture's object frame in the world, as built (``dz_m`` included)."""

    fixture: Fixture
    pos_m: np.ndarray  # (3,) throat centre, world
    rot: np.ndarray  # (3, 3) columns x (cable), y (insertion), z (opening)

    @property
    def design_pos_m(self) -> np.ndarray:
        """Where the throat would be on a flat board (δz = 0): what vision sees."""
        return self.pos_m - np.array([0.0, 0.0, self.fixture.dz_m])


@dataclass(frozen=True)
class ClipReading:
    """Ground truth of one clip at one instant (evaluation only)."""

    touching_opening: bool
    in_pocket: bool
    at_rear_wall: bool
    force_n: float  # magnitude of the total cable-clip contact force
    resist_y_n: float  # that force on the cable along -y of the clip frame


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
    """

    def __init__(self, scene: Scene, *, seed: int = 0) -> None:
        self.scene = scene
        self.rng = np.random.default_rng(seed)
        self.frames = {f.name: self._frame(f) for f in scene.fixtures}
        arms = {
            a.name: panda.PandaArm(f"{a.name}_", a.base_xyz_m, math.radians(a.base_yaw_deg))
            for a in scene.arms
        }
        self.model = mujoco.MjModel.from_xml_string(self._xml(arms))
        self.data = mujoco.MjData(self.model)
        self.arms = {n: _Arm(self.model, a, n) for n, a in arms.items()}
        for a in self.arms.values():
            self.model.dof_frictionloss[a.dof] *= 1.0 - FRICTION_COMPENSATION
        self.nvert = scene.cable.segments + 1
        self.vert_bodies = np.array([self.model.body(f"cable_{i}").id for i in range(self.nvert)])
        self._index_clips()
        self._prev_vel = {n: np.zeros(3) for n in self.arms}
        self._acc = {n: np.zeros(3) for n in self.arms}
        self._jac = {n: np.zeros((6, self.model.nv)) for n in self.arms}
        self._tick = 0
        self._external_tick = -1
        self._external = np.zeros(self.model.nv)
        self._place_hands_on_cable()

    # ------------------------------------------------------------------ build
    def _frame(self, f: Fixture) -> FixtureFrame:
        b = self.scene.board
        z = b.top_z_m + f.spec.opening_height_m + f.dz_m
        return FixtureFrame(f, np.array([f.xy_m[0], f.xy_m[1], z]), yaw_matrix(f.yaw_rad))

    def _xml(self, arms: dict[str, panda.PandaArm]) -> str:
        sc = self.scene
        b = sc.board
        cab = sc.cable.cable
        start = self.frames[sc.cable.start_fixture]
        c_pos = start.pos_m - start.fixture.dz_m * np.array([0, 0, 1.0]) + start.rot[:, 1] * (
            -sc.cable.approach_m
        )
        c_quat = quat_wxyz(start.rot)
        n = sc.cable.segments
        spacing = sc.cable.length_m / n
        clips = "".join(
            clip_body_xml(fr.fixture.name, fr.fixture.spec, tuple(fr.pos_m), fr.fixture.yaw_rad)
            for fr in self.frames.values()
        )
        eqs = []
        for name, ends in (("left", range(GRASP_VERTICES)), ("right", range(n, n - GRASP_VERTICES, -1))):
            for i, v in enumerate(ends):
                eqs.append(
                    f'<connect name="{name}_grasp_{i}" body1="cable_{v}" body2="{arms[name].grasp_body}" '
                    f'anchor="0 0 0" solref="0.002 1"/>'
                )
        bx, by = b.center_xy_m
        hx, hy = b.half_size_xy_m
        # EI = E pi r^4 / 4 comes from young; damping keeps the discrete rod quiet.
        return f"""<mujoco model="clipfix_cell">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{sc.timestep_s}" integrator="discrete" gravity="0 0 -9.81"/>
  <default>{env_default_xml()}</default>
  <worldbody>
    <light name="top" pos="0.5 0 1.5" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="2 2 0.1" contype="{ENV_CONTYPE}" conaffinity="{ENV_CONAFFINITY}"/>
    <geom name="board" class="clipfix_env" type="box" size="{hx} {hy} {b.thickness_m / 2}"
          pos="{bx} {by} {b.top_z_m - b.thickness_m / 2}" rgba="0.55 0.45 0.3 1"/>
    {"".join(a.body_xml() for a in arms.values())}
    {clips}
    <flexcomp name="cable" type="grid" dim="1" count="{n + 1} 1 1"
              spacing="{spacing:.6g} {spacing:.6g} {spacing:.6g}"
              pos="{c_pos[0]:.6g} {c_pos[1]:.6g} {c_pos[2]:.6g}"
              quat="{c_quat[0]:.9g} {c_quat[1]:.9g} {c_quat[2]:.9g} {c_quat[3]:.9g}"
              radius="{cab.radius_m}" mass="{cab.mass_per_m_kg * sc.cable.length_m:.6g}" rgba="0.9 0.3 0.1 1">
      <contact condim="3" contype="{CABLE_CONTYPE}" conaffinity="{CABLE_CONAFFINITY}" selfcollide="none"
               friction="0.3" solref="0.004 1"/>
      <edge equality="true" solref="0.002 1"/>
      <elasticity young="{cab.young_pa}" poisson="0.3" damping="0.002"/>
    </flexcomp>
  </worldbody>
  <equality>
    {"".join(eqs)}
  </equality>
  <actuator>
    {"".join(a.actuator_xml() for a in arms.values())}
  </actuator>
</mujoco>"""

    def _index_clips(self) -> None:
        m = self.model
        self.clip_names = tuple(self.frames)
        self.geom_clip = np.full(m.ngeom, -1, dtype=np.int64)
        self.geom_part = np.full(m.ngeom, -1, dtype=np.int64)
        for ci, name in enumerate(self.clip_names):
            for g in range(m.ngeom):
                gname = m.geom(g).name
                if not gname.startswith(name + "_"):
                    continue
                part = gname[len(name) + 1 :]
                self.geom_clip[g] = ci
                self.geom_part[g] = (
                    PART_REAR if part == "rear" else PART_BASE if part == "base" else PART_OPENING
                )
        self.clip_body = np.array([m.body(n).id for n in self.clip_names])

    def _place_hands_on_cable(self) -> None:
        """Solve IK so each TCP sits on its cable end, then bind the grasps there."""
        m, d = self.model, self.data
        for arm in self.arms.values():
            d.qpos[arm.qpos] = panda.Q_READY
        mujoco.mj_kinematics(m, d)
        start = self.frames[self.scene.cable.start_fixture]
        r_tcp = start.rot @ R_OBJ_TCP
        for name in self.arms:
            v = 0 if name == "left" else self.nvert - 1
            target = d.xpos[self.vert_bodies[v]].copy()
            self.solve_ik_seeded(name, target, r_tcp)
        mujoco.mj_forward(m, d)
        for arm in self.arms.values():
            self.bind_grasp(arm.name)
        mujoco.mj_forward(m, d)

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

    def bind_grasp(self, arm_name: str) -> None:
        """Attach the nearest cable end to the hand where it is now (gripper closes)."""
        m, d = self.model, self.data
        arm = self.arms[arm_name]
        g = arm.grasp_body
        for eq in arm.eqs:
            v = m.eq_obj1id[eq]
            # connect: anchor 1 is in the vertex body, anchor 2 in the grasp body.
            rel = d.xmat[g].reshape(3, 3).T @ (d.xpos[v] - d.xpos[g])
            m.eq_data[eq, 0:3] = 0.0
            m.eq_data[eq, 3:6] = rel
            d.eq_active[eq] = 1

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

    def jacobian(self, arm: str) -> np.ndarray:
        """(6, 7) TCP Jacobian [linear; angular], world frame."""
        a = self.arms[arm]
        jac = self._jac[arm]
        mujoco.mj_jacSite(self.model, self.data, jac[:3], jac[3:], a.site)
        return jac[:, a.dof].copy()

    def ee_twist(self, arm: str, jac: np.ndarray | None = None) -> np.ndarray:
        j = self.jacobian(arm) if jac is None else jac
        return j @ self.dq(arm)

    def bias_torques(self, arm: str) -> np.ndarray:
        """Gravity + Coriolis torques (7,) [Nm] the robot model compensates."""
        return self.data.qfrc_bias[self.arms[arm].dof].copy()

    def measured_torques(self, arm: str) -> np.ndarray:
        """``tau_J``: what the joint torque sensors read (7,) [Nm]."""
        a = self.arms[arm]
        return self.data.actuator_force[a.act].copy()

    def external_wrench_estimate(self, arm: str, jac: np.ndarray) -> np.ndarray:
        """``O_F_ext_hat_K`` (6,): the wrench the robot exerts on its environment.

        The true external joint torques are what the constraints (grasp,
        contacts) apply to the arm; mapping them through the Jacobian
        pseudo-inverse is how the robot estimates the end-effector wrench from
        its joint torque sensors. Added: the model error ``m_e * xdd`` and
        sensor noise (``scene.sensor``).
        """
        a = self.arms[arm]
        tau_ext = self._external_constraint_torques()[a.dof]
        # J^T F = tau  =>  F = (J J^T)^-1 J tau; the sign turns the force on
        # the robot into the force the robot exerts (libfranka's convention).
        f_on_robot = np.linalg.solve(jac @ jac.T + 1e-8 * np.eye(6), jac @ tau_ext)
        s = self.scene.sensor
        wrench = -f_on_robot
        wrench[:3] += s.model_error_mass_kg * self._acc[arm]
        wrench[:3] += self.rng.normal(0.0, s.force_noise_n, 3) if s.force_noise_n else 0.0
        wrench[3:] += self.rng.normal(0.0, s.torque_noise_nm, 3) if s.torque_noise_nm else 0.0
        return wrench

    def _external_constraint_torques(self) -> np.ndarray:
        """(nv,) generalized forces of the grasp and contact rows this step.

        ``qfrc_constraint`` minus the arm's own friction and joint-limit rows:
        ``J_efc^T f_efc`` over the external rows only.
        """
        m, d = self.model, self.data
        if self._external_tick == self._tick:
            return self._external
        n = d.nefc
        if n:
            f = d.efc_force[:n].copy()
            f[np.isin(d.efc_type[:n], _INTERNAL_CONSTRAINTS)] = 0.0
            mujoco.mj_mulJacTVec(m, d, self._external, f)
        else:
            self._external[:] = 0.0
        self._external_tick = self._tick
        return self._external

    # ----------------------------------------------------------------- stepping
    def apply_torques(self, arm: str, tau: np.ndarray) -> bool:
        """Write one arm's joint torques; returns False if they had to be changed.

        Non-finite torques never reach the physics (they are replaced by zero
        plus gravity compensation); finite ones are clipped to the joint limits.
        """
        a = self.arms[arm]
        ok = True
        if not np.all(np.isfinite(tau)):
            tau = self.bias_torques(arm)
            ok = False
        clipped = np.clip(tau, -a.tau_max, a.tau_max)
        if np.any(clipped != tau):
            ok = False
        self.data.ctrl[a.act] = clipped
        return ok

    def step(self) -> None:
        """Advance one control period (``scene.substeps`` physics steps)."""
        for _ in range(self.scene.substeps):
            mujoco.mj_step(self.model, self.data)
        self._tick += 1
        dt = self.scene.control_period_s
        for name, a in self.arms.items():
            jac = self._jac[name]
            mujoco.mj_jacSite(self.model, self.data, jac[:3], None, a.site)
            v = jac[:3, a.dof] @ self.data.qvel[a.dof]
            self._acc[name] = (v - self._prev_vel[name]) / dt
            self._prev_vel[name] = v

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    # ------------------------------------------------------------ ground truth
    def cable_points(self) -> np.ndarray:
        """(N+1, 3) cable vertex positions, world, ordered from the left hand."""
        return self.data.xpos[self.vert_bodies].copy()

    def clip_truth(self) -> list[ClipReading]:
        """Per clip: opening touched, cable in the pocket, rear wall pressed (physics)."""
        m, d = self.model, self.data
        n = len(self.clip_names)
        touch = np.zeros(n, bool)
        rear = np.zeros(n, bool)
        force = np.zeros((n, 3))
        ncon = d.ncon
        if ncon:
            geoms = d.contact.geom[:ncon]
            f6 = np.zeros(6)
            for k in np.nonzero((geoms[:, 0] >= 0) | (geoms[:, 1] >= 0))[0]:
                g0, g1 = geoms[k]
                side = 0 if g0 >= 0 and self.geom_clip[g0] >= 0 else 1 if g1 >= 0 and self.geom_clip[g1] >= 0 else -1
                if side < 0:
                    continue
                other_flex = d.contact.flex[k][1 - side]
                if other_flex < 0:
                    continue
                g = geoms[k][side]
                ci = self.geom_clip[g]
                part = self.geom_part[g]
                mujoco.mj_contactForce(m, d, int(k), f6)
                fw = d.contact.frame[k].reshape(3, 3).T @ f6[:3]
                # The force acts on the second object along +normal.
                on_cable = fw if side == 0 else -fw
                force[ci] += on_cable
                if part == PART_REAR:
                    rear[ci] = True
                elif part == PART_OPENING:
                    touch[ci] = True
        pts = self.cable_points()
        mids = 0.5 * (pts[1:] + pts[:-1])
        allp = np.vstack([pts, mids])
        r = self.scene.cable.cable.radius_m
        out = []
        for ci, name in enumerate(self.clip_names):
            fr = self.frames[name]
            spec = fr.fixture.spec
            local = (allp - fr.pos_m) @ fr.rot
            inside = (
                (np.abs(local[:, 0]) < spec.half_width_m)
                & (local[:, 1] > POCKET_ENTRY_FRACTION * r)
                & (local[:, 1] < spec.rear_wall_y_m)
                & (np.abs(local[:, 2]) < spec.pocket_half_height_m - POCKET_ENTRY_FRACTION * r)
            )
            out.append(
                ClipReading(
                    touching_opening=bool(touch[ci]),
                    in_pocket=bool(inside.any()),
                    at_rear_wall=bool(rear[ci]),
                    force_n=float(np.linalg.norm(force[ci])),
                    resist_y_n=float(-force[ci] @ fr.rot[:, 1]),
                )
            )
        return out


def _rot_err(r: np.ndarray, r_d: np.ndarray) -> np.ndarray:
    """Small-angle rotation error from r to r_d (world), (3,)."""
    e = r_d @ r.T
    return np.array([e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]])
