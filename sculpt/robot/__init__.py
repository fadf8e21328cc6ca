"""The robot cell (Section 5 "Model description" and "Physical limits", Section 6.1).

One Pinocchio model holds the arm (the shipped UR5, ``ur5.urdf``, built from
Universal Robots' DH parameters, or any 6-axis URDF), the turntable as a 7th
revolute joint appended LAST in q, the workpiece frame on the turntable, and a
TCP frame per tool. Everything is batched over T configurations.

Modules: ``model`` (the cell: what it is and its queries), ``kinematics`` (the compiled batched
forward kinematics and point Jacobians), ``ik``, ``tool`` (the loop tool's geometry),
``spheres`` (URDF collision primitives and the spheres fitted to them), ``sphere_pairs``
(compiled gaps of sphere pairs), ``collision`` (the collision model and its distances),
``primitives`` (compiled distances to obstacle primitives), ``clearance`` (the least clearances
every stage asks), ``report`` (cell-check's description and picture).

API (arrays in SI units; "workpiece" = the clay's frame, which turns with the table)::

    from sculpt.robot import Cell
    cell = Cell.from_config(cell_dict, tools=None)  # load_cell(...) dict; tools: name -> Tool (default: from the cell)
    cell.nq, cell.joint_names                       # 6 or 7 (turntable last, named "turntable")
    cell.lower, cell.upper, cell.velocity_limit, cell.acceleration_limit   # (nq,) rad, rad/s, rad/s^2
    cell.rest_q (nq,), cell.has_turntable, cell.turntable_step (rad or None), cell.control_period (s)
    cell.tools (name -> Tool), cell.base_pose (4,4), cell.model (pinocchio.Model)
    cell.shoulder (3,), cell.arm_reach (m), cell.workpiece_distance() (m)
    cell.flange_joint, cell.workpiece_joint, cell.turntable_joint (joint ids), cell.link_names (by joint id)
    data = cell.make_data()                         # scratch (pinocchio.Data); pass to hot loops
    kin = cell.forward(q, data)                     # one forward pass, reusable by the calls below (kin=kin)
    cell.tool_poses(q, tool) -> (T,4,4)             # TCP in the workpiece frame
    cell.tool_world_poses(q, tool) -> (T,4,4)       # TCP in the world frame
    cell.flange_poses(q) -> (T,4,4)                 # flange in the robot base frame (URScript get_actual_tcp_pose with no TCP)
    cell.tool_jacobians(q, tool) -> poses (T,4,4), J (T,6,nq)   # [lin; ang] of the TCP relative to the workpiece,
                                                                 # workpiece coordinates (turntable column included)
    cell.tool_points(q, tool, P_tool=None) -> X (T,S,3), J (T,S,3,nq)   # P_tool (S,3) tool frame, default tool.samples()
    cell.tool_positions(q, tool, P_tool=None) -> X (T,S,3)            # the same without Jacobians
    cell.tool_points_world(q, tool, P_tool=None) -> X (T,S,3), J (T,S,3,nq)   # the same in the world frame
    cell.spheres(q, tool=None) -> centres (T,K,3) world, radii (K,), link (K,) joint id, J (T,K,3,nq)
                                                    # tool given: its handle spheres are appended (on the flange joint)
    cell.world_to_workpiece(q) -> (T,4,4)
    cell.ik(tool, poses (N,4,4) workpiece frame, q_seed=None, turntable="auto") -> IKResult
        # one cut: .q (N,nq), .ok (N,) bool, .residual (N,2) m / rad, .turntable (rad or None),
        # .margin (m), .method (per pose "analytic" | "numeric"), .unreachable (indices);
        # unpacks as `q, ok = cell.ik(...)`; turntable="auto" picks the grid angle, a number fixes it.
    cell.distances(q, tool=None, clay={name: SurfaceDistance}, cutoff=0.05) -> Clearance
        # .obstacle (T,K,O) / .obstacle_dq (T,K,O,nq), .obstacle_names (excluded pairs: +inf),
        # .self_pairs (P,2), .self (T,P), .self_active (M,2) [t, pair] nearer than cutoff, .self_dq (M,nq),
        # .clay[name] (T,K) spheres vs clay / .clay_dq[name] (T,K,nq),
        # .tool_clay[name] (T,S) tool samples vs clay / .tool_clay_dq[name] (T,S,nq),
        # .tool_obstacle (T,S,O) wire samples vs obstacles, .tool_obstacle_active (M,3) [t,s,o], .tool_obstacle_dq (M,nq)
        # .sphere_link (K,), .sphere_radius (K,), .minimum() -> {kind: least distance}
    cell.collision                                  # CollisionModel (sculpt.robot.collision):
        .sphere_set(tool=None) -> local (K,3) in joint frames, radii (K,), joint (K,)
        .self_pairs(tool=None) -> (P,2)            # not adjacent, not touching at rest
        .obstacles -> [Obstacle(name, kind box|cylinder|sphere, size, pose (4,4) world, shape (coal),
                                exclude_links (joint ids))]   # cell obstacles, robot-base, turntable body
        .obstacle_distances(C, radii, link, JC, cutoff) / .sphere_pair_distances(C, radii, JC, pairs, cutoff)
        .surface_distances(sd, X, JX, cutoff, offset=None)   # any points (T,N,3) in the mesh's frame
        .link_spheres {joint: (n,4)}, .primitives {joint: [Primitive]}, .fitted
    sculpt.robot.spheres.coverage_report(prims, spheres) -> {"covered", "overshoot", "spheres"}
    sculpt.robot.ik.solve_paths(cell, poses (N,4,4), path_offsets, path_tool names, q_seed=None)
        -> q (N,nq), ok (N,), turntable angle per path (P,), unreachable [{"path", "index", ...}]
    sculpt.robot.report.describe(cell) -> dict; render_png(cell, q=None) -> PNG bytes
    cell.clamp_turntable(angle) -> angle on the stepper grid

Sign convention: every distance is signed, NEGATIVE = penetration (as in
``sculpt.geometry.surface``). Clay meshes are given in the workpiece frame. Obstacle and
self distances are exact for every pair; clay distances of points farther than
``cutoff`` from the mesh's (cluster) boxes are that box distance, a lower bound
with its gradient, so use margins below ``cutoff``; self-distance Jacobians are
only given for entries nearer than ``cutoff``.

Frames: world = robot base frame unless robot.base_pose says otherwise; the
turntable turns about its top's +z; TCP = ``Tool.flange_to_tool`` on the flange
frame (``robot.flange_frame``, ``tool0`` on the UR5, = UR's DH frame 6).
"""

from .kinematics import Kinematics, inverse_transform
from .model import Cell, CellData

__all__ = ["Cell", "CellData", "Kinematics", "inverse_transform"]
