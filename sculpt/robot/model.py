"""One Pinocchio model of the whole cell: arm, turntable, workpiece and tool frames (Section 5).

The arm chain is read from a URDF (the shipped UR5, ``ur5.urdf``, or ``robot.urdf`` of
cell.json) and its root placed at ``robot.base_pose`` in the world. When the cell has a
turntable, it is one more revolute joint about the turntable top's +z, attached to the universe
and appended LAST, so the decision vector is ``q = (arm joints..., turntable angle)`` (Section 5,
"Model description": the turntable is simply a 7th joint). The workpiece frame sits on the
turntable joint at ``workpiece.pose`` (on the universe when there is no turntable); one TCP frame
per tool sits on the flange at ``Tool.flange_to_tool``.

Every query is batched over configurations ``q`` (T, nq) and evaluated by the compiled kernels of
:mod:`sculpt.robot.kinematics` (which also derives the Jacobians relative to the workpiece).
Model (read-only, shared) and data (scratch of one evaluation) are separate: :meth:`Cell.make_data`
returns a fresh scratch; hot loops pass one in.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.artefacts import fill_defaults, load_schema
from ..core.config import CELL, pose_matrix
from ..core.errors import UserError
from .collision import CollisionModel
from .ik import solve_cut
from .kinematics import (IDENTITY_FRAME, Kinematics, forward_kernel, inverse_transform, point_jacobian_kernel,
                         point_map, spheres_kernel, tcp_kernel, tool_points_kernel, tool_positions_kernel)
from .tool import tools_from_cell

__all__ = ["Cell", "CellData", "Kinematics", "SHIPPED_ROBOTS", "TURN_TIE_DEG", "inverse_transform", "point_map"]

URDF_DIR = Path(__file__).resolve().parent
SHIPPED_ROBOTS = {"ur5": URDF_DIR / "ur5.urdf"}

#: s: the servo period of UR controllers (CB3 125 Hz, e-Series 500 Hz), by ``robot.controller``,
#: when ``robot.control_period_s`` does not give one
CONTROL_PERIOD_S = {"cb3": 0.008, "e-series": 0.002}

#: deg: a table turn at most this much longer than the other way round still counts as the short
#: way (about a half turn either way is as good; the export keeps the trajectory's direction there)
TURN_TIE_DEG = 10.0

#: The turntable joint's effort limit and its body's mass (kg): Pinocchio's model needs both, the
#: kinematics uses neither (the table is position-controlled by its stepper)
TURNTABLE_EFFORT = 1e3
TURNTABLE_MASS_KG = 5.0

#: rad: slack of the rest pose's limit check (a pose given in degrees at a limit rounds either way)
REST_LIMIT_SLACK = 1e-12

#: Turntable angles (one per degree over a full turn) at which the workpiece's reach is measured
REACH_ANGLES_DEG = np.arange(-180.0, 181.0)


def _se3(T: np.ndarray):
    import pinocchio as pin

    return pin.SE3(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


class CellData:
    """Scratch of the cell's evaluations: a ``pinocchio.Data`` plus nothing that outlives a call."""

    def __init__(self, model):
        self.pin = model.createData()


class Cell:
    """The robot cell. Build with :meth:`from_config`; see the package docstring for the API."""

    # ---------------------------------------------------------------- building

    @classmethod
    def from_config(cls, cell: dict, tools: dict | None = None) -> "Cell":
        """Build the cell from cell.json's settings (``sculpt.core.config.load_cell``; what it
        leaves out is filled from the schema's defaults) and its tools
        (``sculpt.robot.tool.tools_from_cell``; built from ``cell`` when None)."""
        root = load_schema(CELL, 1)
        cell = fill_defaults(cell, root)
        if tools is None:
            tools = tools_from_cell(cell)
        return cls(cell, tools)

    def __init__(self, cell: dict, tools: dict):
        """``cell``: cell.json's settings with every default filled; ``tools``: name -> Tool."""
        self.config = cell
        self.file = cell.get("_path")
        robot = cell["robot"]
        self.urdf_path = self._urdf_path(cell, robot)
        self.shipped_robot = next((name for name, p in SHIPPED_ROBOTS.items()
                                   if p.resolve() == self.urdf_path.resolve()), None)
        model = self._arm_model(robot)
        self._add_turntable(model, cell["turntable"])
        self._add_frames(model, cell["workpiece"]["pose"], tools)
        self.model = model
        self.nq = model.nq
        self.has_turntable = self.turntable_joint is not None
        self.joint_names = [model.names[j] for j in range(1, model.njoints)]
        self.link_names = self._link_names()
        self.lower = np.array(model.lowerPositionLimit, dtype=float)
        self.upper = np.array(model.upperPositionLimit, dtype=float)
        self.velocity_limit = np.array(model.velocityLimit, dtype=float)
        self._apply_limits(cell["limits"])
        self.support = self._support()
        self.sign_rel = self.support[self.flange_joint].astype(float) - self.support[self.workpiece_joint]
        self.rest_q = self._rest_pose(cell["rest_q_deg"])
        self._data = self.make_data()
        self._chain = self._revolute_chain()
        self.shoulder, self.arm_reach = self._reach()
        self._check_workpiece_reach()
        self.collision = CollisionModel(self)

    def _arm_model(self, robot: dict):
        """The URDF's arm as a Pinocchio model, its root placed at ``robot.base_pose`` (sets
        ``flange_name``, ``base_pose``, ``arm_nq``)."""
        import pinocchio as pin

        try:
            arm = pin.buildModelFromUrdf(str(self.urdf_path))
        except Exception as e:  # pinocchio raises ValueError/RuntimeError on malformed files
            raise UserError(f"cannot read the URDF {self.urdf_path}: {e}", file=self.file,
                            field="robot.urdf") from None
        if arm.nq != 6 or arm.nv != 6 or any(arm.joints[j].nq != 1 for j in range(1, arm.njoints)):
            raise UserError(f"expected a 6-axis arm of revolute joints, the URDF {self.urdf_path} has "
                            f"nq={arm.nq} over {arm.njoints - 1} joints", file=self.file, field="robot.urdf")
        flange = robot["flange_frame"]
        if not arm.existFrame(flange):
            raise UserError(f"the URDF {self.urdf_path.name} has no frame {flange!r} (frames: "
                            f"{', '.join(f.name for f in arm.frames)})", file=self.file, field="robot.flange_frame")
        self.flange_name = flange
        self.base_pose = pose_matrix(robot["base_pose"])
        base = _se3(self.base_pose)
        for j in range(1, arm.njoints):
            if arm.parents[j] == 0:
                arm.jointPlacements[j] = base * arm.jointPlacements[j]
        for f in arm.frames:
            if f.parentJoint == 0 and f.name != "universe":
                f.placement = base * f.placement
        self.arm_nq = 6
        return arm

    def _add_turntable(self, model, tt: dict | None) -> None:
        """Append the turntable (cell.json ``turntable``, None: none) to ``model`` as a revolute
        joint about its top's +z on the universe (sets ``turntable``, ``turntable_joint``,
        ``turntable_pose``, ``turntable_step``)."""
        import pinocchio as pin

        self.turntable = tt
        self.turntable_joint = None
        self.turntable_pose = None
        self.turntable_step = None
        if tt is None:
            return
        lo, hi = np.radians(tt["limits_deg"])
        if not lo < hi:
            raise UserError(f"expected lower < upper, found {tt['limits_deg']}", file=self.file,
                            field="turntable.limits_deg")
        self.turntable_pose = pose_matrix(tt["pose"])
        self.turntable_joint = model.addJoint(
            0, pin.JointModelRZ(), _se3(self.turntable_pose), "turntable", np.array([TURNTABLE_EFFORT]),
            np.array([np.radians(tt["speed_deg_s"])]), np.array([lo]), np.array([hi]))
        model.appendBodyToJoint(self.turntable_joint, pin.Inertia.FromCylinder(
            TURNTABLE_MASS_KG, tt["radius_mm"] * 1e-3, tt["height_mm"] * 1e-3), pin.SE3.Identity())
        model.addJointFrame(self.turntable_joint, 0)
        self.turntable_step = np.radians(tt["step_deg"])

    def _add_frames(self, model, workpiece_pose: dict, tools: dict) -> None:
        """Add the workpiece frame (on the turntable, else the universe) and one TCP frame per tool
        on the flange (sets ``workpiece_joint``/``_placement``, ``flange_joint``/``_placement``,
        ``tools``, ``tool_joint_placement``)."""
        import pinocchio as pin

        self.workpiece_joint = 0 if self.turntable_joint is None else self.turntable_joint
        self.workpiece_placement = pose_matrix(workpiece_pose)
        model.addFrame(pin.Frame("workpiece", self.workpiece_joint, _se3(self.workpiece_placement),
                                 pin.FrameType.OP_FRAME))
        fid = model.getFrameId(self.flange_name)
        self.flange_joint = int(model.frames[fid].parentJoint)
        self.flange_placement = np.array(model.frames[fid].placement.homogeneous)  # flange in its joint frame
        self.tools = dict(tools)
        self.tool_joint_placement = {}
        for name, tool in self.tools.items():
            P = self.flange_placement @ tool.flange_to_tool
            self.tool_joint_placement[name] = P
            model.addFrame(pin.Frame(f"tcp_{name}", self.flange_joint, _se3(P), pin.FrameType.OP_FRAME))

    def _support(self) -> np.ndarray:
        """(njoints, nv) bool: support[j, k] when joint k moves joint j's body."""
        model = self.model
        support = np.zeros((model.njoints, model.nv), dtype=bool)
        for j in range(1, model.njoints):
            for k in model.supports[j]:
                if k > 0:
                    support[j, model.idx_vs[k]] = True
        return support

    def _rest_pose(self, rest_q_deg) -> np.ndarray:
        """(nq,) the rest pose (rad): the arm's joints from ``rest_q_deg``, the turntable at 0."""
        rest = np.radians(np.asarray(rest_q_deg, dtype=float))
        rest_q = np.zeros(self.nq)
        rest_q[:len(rest)] = rest[:self.nq]
        bad = np.flatnonzero((rest_q < self.lower - REST_LIMIT_SLACK) | (rest_q > self.upper + REST_LIMIT_SLACK))
        if len(bad):
            raise UserError(f"rest pose joint {self.joint_names[bad[0]]} = {np.degrees(rest_q[bad[0]]):g} deg "
                            f"is outside its limits [{np.degrees(self.lower[bad[0]]):g}, "
                            f"{np.degrees(self.upper[bad[0]]):g}] deg", file=self.file, field="rest_q_deg")
        return rest_q

    def _reach(self) -> tuple[np.ndarray, float]:
        """Shoulder point (3,) (world; origin of the second arm joint, on the first joint's axis for
        the usual arms) and arm length (m): the joint origins' chain from there to the flange at
        q = 0, which bounds the flange's distance from the shoulder."""
        kin = self.forward(np.zeros((1, self.nq)), jacobians=False)
        arm = [j for j in range(1, self.model.njoints) if j != self.turntable_joint]
        pts = [kin.oMi[0, j][:3, 3] for j in arm[1:]]
        pts.append((kin.oMi[0, self.flange_joint] @ self.flange_placement)[:3, 3])
        pts = np.array(pts)
        return pts[0], float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())

    def workpiece_distance(self) -> float:
        """Least distance (m) from the shoulder to the workpiece origin over all turntable angles."""
        if not self.has_turntable:
            return float(np.linalg.norm(self.world_to_workpiece(self.rest_q[None])[0, :3, 3] - self.shoulder))
        q = np.tile(self.rest_q, (len(REACH_ANGLES_DEG), 1))
        q[:, -1] = np.clip(np.radians(REACH_ANGLES_DEG), self.lower[-1], self.upper[-1])
        W = self.world_to_workpiece(q)
        return float(np.linalg.norm(W[:, :3, 3] - self.shoulder, axis=1).min())

    def _check_workpiece_reach(self) -> None:
        longest = max((t.handle_length + t.depth for t in self.tools.values()), default=0.0)
        d = self.workpiece_distance()
        if d > self.arm_reach + longest:
            raise UserError(f"the workpiece origin is {d:.3f} m from the robot's shoulder, beyond its reach of "
                            f"{self.arm_reach:.3f} m plus the longest tool ({longest:.3f} m)", file=self.file,
                            field="workpiece.pose" if not self.has_turntable else "turntable.pose")

    def _urdf_path(self, cell: dict, robot: dict) -> Path:
        if robot["urdf"]:
            p = Path(robot["urdf"])
            if not p.is_absolute():
                p = Path(cell.get("_dir", ".")) / p
            if not p.is_file():
                raise UserError(f"no such URDF file: {p}", file=cell.get("_path"), field="robot.urdf")
            return p
        name = robot["model"]
        if name not in SHIPPED_ROBOTS:
            raise UserError(f"unknown robot: expected one of {sorted(SHIPPED_ROBOTS)} or robot.urdf, found {name!r}",
                            file=cell.get("_path"), field="robot.model")
        return SHIPPED_ROBOTS[name]

    def _link_names(self) -> list[str]:
        """Name of the body each joint carries (the URDF child link), index = joint id."""
        import pinocchio as pin

        names = ["universe"] * self.model.njoints
        for f in self.model.frames:
            if f.type == pin.FrameType.BODY and names[f.parentJoint] == "universe" and f.parentJoint > 0:
                names[f.parentJoint] = f.name
        if self.turntable_joint is not None:
            names[self.turntable_joint] = "turntable"
        return names

    def _apply_limits(self, limits: dict) -> None:
        v = limits["joint_speed_rad_s"]
        if v is not None:
            v = np.broadcast_to(np.asarray(v, dtype=float), (self.arm_nq,)) if np.ndim(v) == 0 else np.asarray(v, float)
            if v.shape != (self.arm_nq,) or not np.all(v > 0):
                raise UserError(f"expected one positive speed or {self.arm_nq}, found {limits['joint_speed_rad_s']!r}",
                                file=self.file, field="limits.joint_speed_rad_s")
            self.velocity_limit[:self.arm_nq] = v
        a = np.asarray(limits["joint_accel_rad_s2"], dtype=float)
        a = np.broadcast_to(a, (self.nq,)).copy() if a.ndim == 0 else a
        if a.shape == (self.arm_nq,) and self.has_turntable:
            a = np.concatenate([a, [a.max()]])
        if a.shape != (self.nq,) or not np.all(a > 0):
            raise UserError(f"expected one positive acceleration or one per joint, found {a.tolist()}",
                            file=self.file, field="limits.joint_accel_rad_s2")
        self.acceleration_limit = a

    # ------------------------------------------------------------------- helpers

    def make_data(self) -> CellData:
        """A fresh scratch for evaluations (one per thread / hot loop)."""
        return CellData(self.model)

    @property
    def control_period(self) -> float:
        """Robot controller period (s): ``robot.control_period_s``, else the controller's
        (:data:`CONTROL_PERIOD_S`)."""
        robot = self.config["robot"]
        if robot["control_period_s"]:
            return float(robot["control_period_s"])
        return CONTROL_PERIOD_S[robot["controller"]]

    def tool(self, tool):
        """A Tool from a name or a Tool (must be one of the cell's tools)."""
        name = tool if isinstance(tool, str) else tool.name
        if name not in self.tools:
            raise UserError(f"unknown tool {name!r}: the cell has {', '.join(self.tools)}", file=self.file,
                            field="tools")
        return self.tools[name]

    def _q(self, q) -> tuple[np.ndarray, bool]:
        q = np.asarray(q, dtype=float)
        single = q.ndim == 1
        q = np.atleast_2d(q)
        if q.shape[1] != self.nq:
            raise ValueError(f"q must have {self.nq} columns ({', '.join(self.joint_names)}), got shape {q.shape}")
        return q, single

    def _revolute_chain(self):
        """The chain as arrays for :func:`.kinematics.forward_kernel` when all joints are one-angle revolute
        joints (what the batched forward pass handles); else None. In Pinocchio's order (parents
        first): ``index`` (n, 4) int64 rows (joint, parent, q index, v index); ``placement``
        (n, 4, 4) in the parent; ``axis`` (n, 3); Rodrigues' constant parts ``K`` = [axis]x and
        ``aa`` = axis axis^T (n, 3, 3)."""
        axes = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}
        index, placement, axis, K, aa = [], [], [], [], []
        for j in range(1, self.model.njoints):
            jm = self.model.joints[j]
            kind = jm.shortname()
            if kind in axes:
                a = np.array(axes[kind])
            elif kind == "JointModelRevoluteUnaligned":
                a = np.array(jm.extract().axis, dtype=float)
            else:
                return None
            index.append((j, int(self.model.parents[j]), int(jm.idx_q), int(jm.idx_v)))
            placement.append(np.array(self.model.jointPlacements[j].homogeneous))
            axis.append(a)
            # Rodrigues' constant parts: R = c I + s [a]x + (1 - c) a a^T
            K.append([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
            aa.append(np.outer(a, a))
        if sorted(i[3] for i in index) != list(range(self.model.nv)):
            return None                            # the kernel writes every column of J once
        n = len(index)
        return (np.array(index, dtype=np.int64).reshape(n, 4), np.array(placement, dtype=float).reshape(n, 4, 4),
                np.array(axis, dtype=float).reshape(n, 3), np.array(K, dtype=float).reshape(n, 3, 3),
                np.array(aa, dtype=float).reshape(n, 3, 3))

    def forward(self, q, data: CellData | None = None, jacobians: bool = True) -> Kinematics:
        """Joint placements (T, njoints, 4, 4) and the world joint Jacobian (T, 6, nv) of q (T, nq).

        Batched over T on Pinocchio's model (its joint placements and axes) by one compiled
        kernel (:func:`.kinematics.forward_kernel`, ~1 us per configuration): a Python loop of one Pinocchio
        call per configuration spends 95 % of its time converting the results. Equal to
        :meth:`forward_pinocchio` to rounding (tests/test_robot_model.py)."""
        if self._chain is None:
            return self.forward_pinocchio(q, data, jacobians)
        q, _ = self._q(q)
        q = np.ascontiguousarray(q, dtype=np.float64)       # one compiled signature
        T, nj, nv = len(q), self.model.njoints, self.model.nv
        oMi = np.empty((T, nj, 4, 4))
        J = np.empty((T if jacobians else 0, 6, nv))
        forward_kernel(q, *self._chain, oMi, J, bool(jacobians))
        return Kinematics(oMi, J if jacobians else None)

    def forward_pinocchio(self, q, data: CellData | None = None, jacobians: bool = True) -> Kinematics:
        """:meth:`forward` by one ``pinocchio.computeJointJacobians`` (or ``forwardKinematics``) per
        configuration."""
        import pinocchio as pin

        q, _ = self._q(q)
        data = data or self._data
        model, d = self.model, data.pin
        T, nj = len(q), model.njoints
        oMi = np.empty((T, nj, 4, 4))
        J = np.empty((T, 6, model.nv)) if jacobians else None
        for t in range(T):
            if jacobians:
                pin.computeJointJacobians(model, d, q[t])
                J[t] = d.J
            else:
                pin.forwardKinematics(model, d, q[t])
            for j in range(nj):
                oMi[t, j] = d.oMi[j].homogeneous
        return Kinematics(oMi, J)

    def point_jacobian_world(self, kin: Kinematics, joint, P: np.ndarray) -> np.ndarray:
        """World velocity Jacobian (T, ..., 3, nv) of world points P (T, ..., 3) carried by ``joint``
        (an int, or an int array matching P's middle axes)."""
        J = kin.J
        joint = np.asarray(joint)
        if joint.size and (joint == joint.flat[0]).all():
            joint = joint.flat[0]
        P = np.asarray(P)
        T, N, nv = len(P), int(np.prod(P.shape[1:-1], dtype=np.int64)), J.shape[-1]
        if joint.size == 0 or N == 0:
            return np.zeros(P.shape + (nv,))
        # one compiled pass: no (T, ..., 3, nv) temporaries but the result
        if joint.ndim == 0:
            jt = joint.reshape(1, 1)
        elif joint.ndim <= P.ndim - 2:          # the middle axes only: one row for every t
            jt = np.broadcast_to(joint, P.shape[1:-1]).reshape(1, N)
        else:
            jt = np.broadcast_to(joint, P.shape[:-1]).reshape(T, N)
        out = np.empty((T, N, 3, nv))
        point_jacobian_kernel(np.ascontiguousarray(J, dtype=np.float64),
                              np.ascontiguousarray(P, dtype=np.float64).reshape(T, N, 3),
                              np.ascontiguousarray(jt, dtype=np.int64), self.support, joint.ndim == 0, out)
        return out.reshape(P.shape + (nv,))

    # --------------------------------------------------------------- the API

    def world_to_workpiece(self, q, data: CellData | None = None, kin: Kinematics | None = None) -> np.ndarray:
        """(T, 4, 4) pose of the workpiece frame in the world (it turns with the turntable)."""
        kin = kin or self.forward(q, data, jacobians=False)
        return kin.oMi[:, self.workpiece_joint] @ self.workpiece_placement

    def tool_poses(self, q, tool, data: CellData | None = None, kin: Kinematics | None = None) -> np.ndarray:
        """(T, 4, 4) TCP of ``tool`` in the WORKPIECE frame for q (T, nq)."""
        tool = self.tool(tool)
        kin = kin or self.forward(q, data, jacobians=False)
        X = kin.oMi[:, self.flange_joint] @ self.tool_joint_placement[tool.name]
        return inverse_transform(self.world_to_workpiece(None, kin=kin)) @ X

    def tool_world_poses(self, q, tool, data: CellData | None = None, kin: Kinematics | None = None) -> np.ndarray:
        """(T, 4, 4) TCP of ``tool`` in the world frame."""
        tool = self.tool(tool)
        kin = kin or self.forward(q, data, jacobians=False)
        return kin.oMi[:, self.flange_joint] @ self.tool_joint_placement[tool.name]

    def flange_poses(self, q, data: CellData | None = None) -> np.ndarray:
        """(T, 4, 4) flange frame (``robot.flange_frame``) in the robot BASE frame (what a UR controller
        reports as the TCP with no TCP offset; ``robot.base_pose`` removed)."""
        kin = self.forward(q, data, jacobians=False)
        return inverse_transform(self.base_pose) @ kin.oMi[:, self.flange_joint] @ self.flange_placement

    def tool_jacobians(self, q, tool, data: CellData | None = None, kin: Kinematics | None = None):
        """TCP poses (T, 4, 4) in the workpiece frame and J (T, 6, nq): rows [linear; angular]
        velocity of the TCP relative to the workpiece, in workpiece coordinates."""
        tool = self.tool(tool)
        kin = kin if kin is not None and kin.J is not None else self.forward(q, data)
        # one compiled pass over the configurations, by the operations of the numpy code:
        #   W = world_to_workpiece, X = oMi[flange] @ tool placement,
        #   lin = (Jv + Jw x X_t) * sign_rel, ang = Jw * sign_rel,
        #   Jrel = [R_W^T lin; R_W^T ang], pose = inverse_transform(W) @ X
        T, nv = len(kin.oMi), kin.J.shape[-1]
        pose, Jrel = np.empty((T, 4, 4)), np.empty((T, 6, nv))
        tcp_kernel(np.ascontiguousarray(kin.oMi, dtype=np.float64), self.workpiece_joint, self.workpiece_placement,
                   self.flange_joint, self.tool_joint_placement[tool.name],
                   np.ascontiguousarray(kin.J, dtype=np.float64), self.sign_rel, pose, Jrel)
        return pose, Jrel

    def tool_points(self, q, tool, P_tool: np.ndarray | None = None, data: CellData | None = None,
                    kin: Kinematics | None = None, tcp=None):
        """Points P_tool (S, 3) of the tool frame (default: ``tool.samples()``) in the workpiece
        frame: X (T, S, 3) and their Jacobians J (T, S, 3, nq). ``tcp``: the (poses, J) that
        :meth:`tool_jacobians` returned for this q, to map several point sets from one of them."""
        tool = self.tool(tool)
        P_tool = tool.samples() if P_tool is None else np.asarray(P_tool, dtype=float)
        pose, Jt = self.tool_jacobians(q, tool, data, kin) if tcp is None else tcp
        Ph = np.concatenate([P_tool, np.ones((len(P_tool), 1))], axis=1)          # (S, 4)
        # X = Ph @ pose[:3]^T, JX = Ph @ point_map(Jlin, Jang, R) in one compiled pass
        T, S = len(pose), len(P_tool)
        X, JX = np.empty((T, S, 3)), np.empty((T, S, 3, Jt.shape[2]))
        tool_points_kernel(Ph, np.ascontiguousarray(pose, dtype=np.float64),
                           np.ascontiguousarray(Jt, dtype=np.float64), X, JX)
        return X, JX

    def tool_positions(self, q, tool, P_tool: np.ndarray | None = None, data: CellData | None = None,
                       kin: Kinematics | None = None, poses: np.ndarray | None = None) -> np.ndarray:
        """Points P_tool (S, 3) of the tool frame (default ``tool.samples()``) in the workpiece
        frame, without Jacobians: X (T, S, 3). ``poses``: the :meth:`tool_poses` of this q."""
        tool = self.tool(tool)
        P_tool = tool.samples() if P_tool is None else np.asarray(P_tool, dtype=float)
        if poses is None:
            if len(q) == 0:
                return np.zeros((0, len(P_tool), 3))
            poses = self.tool_poses(np.asarray(q, dtype=float), tool, data=data, kin=kin)
        X = np.empty((len(poses), len(P_tool), 3))
        tool_positions_kernel(np.ascontiguousarray(P_tool), np.ascontiguousarray(poses, dtype=np.float64), X)
        return X                                                    # P_tool @ R^T + t

    def tool_points_world(self, q, tool, P_tool: np.ndarray | None = None, data: CellData | None = None,
                          kin: Kinematics | None = None):
        """Points P_tool (S, 3) of the tool frame (default ``tool.samples()``) in the WORLD frame:
        X (T, S, 3) and their world velocity Jacobians (T, S, 3, nq) (turntable column zero)."""
        tool = self.tool(tool)
        P_tool = tool.samples() if P_tool is None else np.asarray(P_tool, dtype=float)
        kin = kin if kin is not None and kin.J is not None else self.forward(q, data)
        Xw = kin.oMi[:, self.flange_joint] @ self.tool_joint_placement[tool.name]
        Ph = np.concatenate([P_tool, np.ones((len(P_tool), 1))], axis=1)
        X = Ph @ np.swapaxes(Xw[:, :3, :], 1, 2)
        Xh = np.concatenate([X, np.ones(X.shape[:2] + (1,))], axis=2)
        JX = (Xh @ point_map(kin.J[:, :3], kin.J[:, 3:])).reshape(X.shape + (self.nq,))
        JX *= self.support[self.flange_joint]
        return X, JX

    def sphere_centres(self, q, tool=None, data: CellData | None = None, kin: Kinematics | None = None):
        """Collision sphere centres (T, K, 3) in the WORLD frame, radii (K,) and link (K,), without
        Jacobians (the same numbers :meth:`spheres` gives)."""
        kin = kin or self.forward(q, data, jacobians=False)
        local, radii, link = self.collision.sphere_set(tool)
        C = np.empty((len(kin.oMi), len(link), 3))
        # t + R[:, 0] l0 + R[:, 1] l1 + R[:, 2] l2 per sphere, compiled (no (T, K, 4, 4) gather)
        spheres_kernel(np.ascontiguousarray(kin.oMi, dtype=np.float64), np.ascontiguousarray(local, dtype=np.float64),
                       np.ascontiguousarray(link, dtype=np.int64), np.zeros((0, 6, self.model.nv)), IDENTITY_FRAME,
                       np.zeros((0, self.model.nv)), False, C, np.zeros((0, 0, 3, self.model.nv)))
        return C, radii, link

    def spheres(self, q, tool=None, data: CellData | None = None, kin: Kinematics | None = None):
        """Collision spheres of the arm (and the handle of ``tool`` when given).

        Returns centres (T, K, 3) in the WORLD frame, radii (K,), link (K,) joint id carrying each
        sphere, J (T, K, 3, nq) world velocity Jacobians of the centres.
        """
        kin = kin if kin is not None and kin.J is not None else self.forward(q, data)
        local, radii, link = self.collision.sphere_set(tool)
        T, K, nv = len(kin.oMi), len(link), kin.J.shape[-1]
        # the centres (:meth:`sphere_centres`) and JC = [C, 1] @ point_map(Jlin, Jang) times the
        # joints that carry each sphere, in one compiled pass
        C, JC = np.empty((T, K, 3)), np.empty((T, K, 3, nv))
        spheres_kernel(np.ascontiguousarray(kin.oMi, dtype=np.float64), np.ascontiguousarray(local, dtype=np.float64),
                       np.ascontiguousarray(link, dtype=np.int64), np.ascontiguousarray(kin.J, dtype=np.float64),
                       IDENTITY_FRAME, np.tile(self.support[link], (1, 3)).astype(np.float64), True, C, JC)
        return C, radii, link, JC

    # ---------------------------------------------------------------- the rest

    def ik(self, tool, poses, q_seed=None, **kw):
        """Joint vectors for a sequence of TCP poses in the workpiece frame; see :func:`sculpt.robot.ik.solve_cut`."""
        return solve_cut(self, tool, poses, q_seed=q_seed, **kw)

    def distances(self, q, tool=None, **kw):
        """Clearances of the cell at q; see :meth:`sculpt.robot.collision.CollisionModel.distances`."""
        return self.collision.distances(q, tool=tool, **kw)

    def clamp_turntable(self, angle):
        """Turntable angles snapped to the stepper grid (``turntable.step_deg``)."""
        if self.turntable_step is None:
            return np.asarray(angle, float)
        return np.round(np.asarray(angle, float) / self.turntable_step) * self.turntable_step
