"""A YuMi-like dual-arm model (ABB IRB 14000) written from its published kinematic facts.

The joint offsets, axes, position and velocity limits are those of the public ROS description
(`../shared/paper/yumi_kinematics.md`): every arm joint is revolute about its local z axis, chain order
1, 2, 7, 3, 4, 5, 6, offsets parent -> child. The URDF is generated here as text, so nothing is
downloaded or shipped; its collision shapes (cylinders between consecutive joint origins, boxes for the
body and the grippers) are this project's coarse stand-ins for the meshes, sized to the real links.

Frames: the world is the trial frame (the cloth centred on the origin of the table plane z = 0,
x and y as in `trtm_bench.cloth`, z up). The robot's body frame sits on the table at `BASE_XYZ` facing
+x, so the arms reach forward over the cloth; see `BASE_XYZ` for why there.

The tool point of each arm (`gripper_{r,l}_tcp`) is the pinch point between the finger pads: on the
gripper axis, `FINGER_BASE_Z + FINGER_PAD_Z` past the gripper base. That pad length is this project's
choice (the facts give the finger joints, not the finger shape).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from xml.sax.saxutils import quoteattr

import numpy as np

# --- the published facts ----------------------------------------------------------------------------
# (name suffix, xyz parent -> child, rpy, lower, upper) of the right arm in chain order.
ARM_JOINTS_R: tuple[tuple[str, tuple[float, float, float], tuple[float, float, float], float, float], ...] = (
    ("1", (0.05355, -0.0725, 0.41492), (-0.9795, -0.5682, -2.3155), -2.941, 2.941),
    ("2", (0.03, 0.0, 0.1), (math.pi / 2, 0.0, 0.0), -2.505, 0.759),
    ("7", (-0.03, 0.17283, 0.0), (-math.pi / 2, 0.0, 0.0), -2.941, 2.941),
    ("3", (-0.04188, 0.0, 0.07873), (math.pi / 2, -math.pi / 2, 0.0), -2.155, 1.396),
    ("4", (0.0405, 0.16461, 0.0), (-math.pi / 2, 0.0, 0.0), -5.061, 5.061),
    ("5", (-0.027, 0.0, 0.10039), (math.pi / 2, 0.0, 0.0), -1.536, 2.409),
    ("6", (0.027, 0.029, 0.0), (-math.pi / 2, 0.0, 0.0), -3.997, 3.997),
)
# The left arm mounts mirrored about the body's xz plane; its chain below the mount is the same.
MOUNT_L = ((0.05355, 0.0725, 0.41492), (0.9781, -0.5716, 2.3180))
VELOCITY_LIMITS = {"1": math.pi, "2": math.pi, "7": math.pi, "3": math.pi, "4": 6.98, "5": 6.98, "6": 6.98}
GRIPPER_BASE = ((0.0, 0.0, 0.007), (0.0, 0.0, math.pi))  # on link 7
FINGER_BASE_Z = 0.0837  # finger joints from the gripper base, m
FINGER_TRAVEL = 0.025  # each finger opens 0..0.025 m
FINGER_VELOCITY = 0.025  # m/s, not among the facts: a slow servo finger

# --- this project's choices -----------------------------------------------------------------------
FINGER_PAD_Z = 0.03  # pinch point past the finger joints, m (finger shape is not among the facts)
TCP_Z = FINGER_BASE_Z + FINGER_PAD_Z
# Where the body frame stands in the trial world: on the table (z = 0), behind the cloth on -x, facing +x,
# the camera above the cloth. `trtm-bench robot place` (30 random flings, pick-places and drags of the
# 0.30 m square, every 25th gripper point) reaches at x = -0.40: fling 100 % (99 % pointing straight
# down), pick-place 100 % (99 %), drag 100 % (96 %); at -0.55 far picks fall out of reach (fling 98 %,
# drag 92 %) and at -0.25 the fling's pull-back lands against the body (87 % pointing down).
BASE_XYZ = (-0.40, 0.0, 0.0)
TABLE_TOP_Z = 0.0

HOME_R = (-1.298, -0.085, 0.359, 0.73, -0.221, -0.166, 1.676)
HOME_L = (1.543, -0.094, -0.597, 0.73, 0.34, -0.174, -0.969)

ARMS = ("r", "l")  # arm 0 = right (-y side of the body), arm 1 = left (+y side)
ARM_JOINT_ORDER = tuple(j[0] for j in ARM_JOINTS_R)  # 1, 2, 7, 3, 4, 5, 6

# Collision radii (m) of the link cylinders, shoulder to wrist.
_LINK_RADIUS = {"1": 0.055, "2": 0.055, "7": 0.05, "3": 0.045, "4": 0.045, "5": 0.04, "6": 0.035, "7w": 0.035}
_BODY_BOX = ((-0.08, 0.0, 0.2), (0.30, 0.40, 0.40))  # centre, size in the body frame, m
_GRIPPER_BOX = ((0.0, 0.0, 0.045), (0.08, 0.045, 0.075))
_FINGER_BOX = (0.016, 0.008, FINGER_PAD_Z + 0.012)


def joint_name(arm: str, suffix: str) -> str:
    """The URDF name of arm joint `suffix` ('1'..'7') of arm 'r' or 'l', as in the public description."""
    return f"yumi_joint_{suffix}_{arm}"


def _f(x: float) -> str:
    return repr(float(x))


def _xyz(v) -> str:
    return " ".join(_f(x) for x in v)


def _rpy_z_to(direction: np.ndarray) -> tuple[float, float, float]:
    """Roll-pitch-yaw that turns the local z axis onto `direction` (for a cylinder along a segment)."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    pitch = math.atan2(math.hypot(d[0], d[1]), d[2])
    yaw = math.atan2(d[1], d[0])
    return 0.0, pitch, yaw  # R = Rz(yaw) Ry(pitch): z -> (sin p cos y, sin p sin y, cos p)


def _inertial(mass: float) -> str:
    i = 1e-3 * mass
    return (f'<inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="{_f(mass)}"/>'
            f'<inertia ixx="{_f(i)}" ixy="0" ixz="0" iyy="{_f(i)}" iyz="0" izz="{_f(i)}"/></inertial>')


def _cylinder(end: tuple[float, float, float], radius: float) -> str:
    """Collision + visual cylinder from the link origin to `end` (the next joint origin), with end spheres."""
    end_v = np.asarray(end, float)
    length = float(np.linalg.norm(end_v))
    mid = end_v / 2
    rpy = _rpy_z_to(end_v)
    geom = f'<geometry><cylinder radius="{_f(radius)}" length="{_f(length)}"/></geometry>'
    body = f'<origin xyz="{_xyz(mid)}" rpy="{_xyz(rpy)}"/>{geom}'
    sphere = f'<geometry><sphere radius="{_f(radius)}"/></geometry>'
    out = f"<visual>{body}</visual><collision>{body}</collision>"
    for p in ((0.0, 0.0, 0.0), end_v):
        out += f'<collision><origin xyz="{_xyz(p)}" rpy="0 0 0"/>{sphere}</collision>'
    return out


def _box(centre, size) -> str:
    body = f'<origin xyz="{_xyz(centre)}" rpy="0 0 0"/><geometry><box size="{_xyz(size)}"/></geometry>'
    return f"<visual>{body}</visual><collision>{body}</collision>"


def make_urdf(base_xyz: tuple[float, float, float] = BASE_XYZ, base_yaw: float = 0.0, name: str = "yumi") -> str:
    """The model as URDF text: world -> body (at `base_xyz`, turned `base_yaw` about z) -> two 7-joint
    arms -> gripper base -> two prismatic fingers and a fixed tool point per arm."""
    parts = [f'<?xml version="1.0"?>\n<robot name={quoteattr(name)}>',
             '<link name="world"/>',
             f'<link name="yumi_body">{_inertial(15.0)}{_box(*_BODY_BOX)}</link>',
             ('<joint name="yumi_base_joint" type="fixed"><parent link="world"/><child link="yumi_body"/>'
              f'<origin xyz="{_xyz(base_xyz)}" rpy="0 0 {_f(base_yaw)}"/></joint>')]
    for arm in ARMS:
        parent = "yumi_body"
        for k, (suffix, xyz, rpy, lo, hi) in enumerate(ARM_JOINTS_R):
            if k == 0 and arm == "l":
                xyz, rpy = MOUNT_L
            link = f"yumi_link_{suffix}_{arm}"
            nxt = ARM_JOINTS_R[k + 1][1] if k + 1 < len(ARM_JOINTS_R) else GRIPPER_BASE[0]
            radius = _LINK_RADIUS["7w" if k + 1 == len(ARM_JOINTS_R) else suffix]
            ball = f'<geometry><sphere radius="{_f(radius)}"/></geometry>'
            geom = _cylinder(nxt, radius) if np.linalg.norm(nxt) > 0.02 else \
                f'<collision><origin xyz="0 0 0" rpy="0 0 0"/>{ball}</collision>'
            parts.append(f'<link name="{link}">{_inertial(1.0)}{geom}</link>')
            parts.append(
                f'<joint name="{joint_name(arm, suffix)}" type="revolute"><parent link="{parent}"/>'
                f'<child link="{link}"/><origin xyz="{_xyz(xyz)}" rpy="{_xyz(rpy)}"/><axis xyz="0 0 1"/>'
                f'<limit lower="{_f(lo)}" upper="{_f(hi)}" effort="20" velocity="{_f(VELOCITY_LIMITS[suffix])}"/>'
                "</joint>")
            parent = link
        gb = f"gripper_{arm}_base"
        parts.append(f'<link name="{gb}">{_inertial(0.2)}{_box(*_GRIPPER_BOX)}</link>')
        parts.append(f'<joint name="gripper_{arm}_joint" type="fixed"><parent link="{parent}"/><child link="{gb}"/>'
                     f'<origin xyz="{_xyz(GRIPPER_BASE[0])}" rpy="{_xyz(GRIPPER_BASE[1])}"/></joint>')
        for side, sign in (("r", -1.0), ("l", 1.0)):
            fl = f"gripper_{arm}_finger_{side}"
            centre = (0.0, sign * _FINGER_BOX[1] / 2, _FINGER_BOX[2] / 2)
            parts.append(f'<link name="{fl}">{_inertial(0.01)}{_box(centre, _FINGER_BOX)}</link>')
            # Both fingers open outwards along the gripper's y axis (the right one along -y).
            parts.append(
                f'<joint name="gripper_{arm}_joint_{side}" type="prismatic"><parent link="{gb}"/><child link="{fl}"/>'
                f'<origin xyz="0 {_f(sign * 0.0065)} {_f(FINGER_BASE_Z)}" rpy="0 0 0"/><axis xyz="0 {_f(sign)} 0"/>'
                f'<limit lower="0" upper="{_f(FINGER_TRAVEL)}" effort="20" velocity="{_f(FINGER_VELOCITY)}"/></joint>')
        tcp = f"gripper_{arm}_tcp"
        parts.append(f'<link name="{tcp}">{_inertial(0.001)}</link>')
        parts.append(f'<joint name="{tcp}_joint" type="fixed"><parent link="{gb}"/><child link="{tcp}"/>'
                     f'<origin xyz="0 0 {_f(TCP_Z)}" rpy="0 0 0"/></joint>')
    parts.append("</robot>\n")
    return "\n".join(parts)


@dataclass
class ArmIndex:
    """Where one arm lives in the Pinocchio model: its joints' `q` / `v` indices and its tool frame."""

    arm: str
    joint_names: tuple[str, ...]
    idx_q: np.ndarray  # [7] int
    idx_v: np.ndarray  # [7] int
    finger_idx_q: np.ndarray  # [2] int
    tcp_frame: int
    lower: np.ndarray  # [7] rad
    upper: np.ndarray  # [7] rad
    velocity: np.ndarray  # [7] rad/s


class YuMi:
    """The dual-arm model: URDF text, a Pinocchio model of it, and forward kinematics.

    Args:
        base_xyz: body frame in the trial world, m (default `BASE_XYZ`).
        base_yaw: rotation of the body about z, rad (0: the arms reach along +x).

    Attributes:
        urdf: the URDF text; joint_names: `[nq]` names in `q` order (14 arm joints, 4 finger joints);
        arms: `{"r": ArmIndex, "l": ArmIndex}`; lower, upper, velocity: `[nq]` limits.
    """

    def __init__(self, base_xyz: tuple[float, float, float] = BASE_XYZ, base_yaw: float = 0.0) -> None:
        import pinocchio as pin

        self.base_xyz = tuple(float(v) for v in base_xyz)
        self.base_yaw = float(base_yaw)
        self.urdf = make_urdf(self.base_xyz, self.base_yaw)
        self.model = pin.buildModelFromXML(self.urdf)
        self.data = self.model.createData()
        names = list(self.model.names)[1:]
        if any(self.model.joints[i].nq != 1 for i in range(1, self.model.njoints)):
            raise RuntimeError("yumi model: expected single-dof joints only")
        order = np.argsort([self.model.joints[self.model.getJointId(n)].idx_q for n in names])
        self.joint_names: tuple[str, ...] = tuple(names[i] for i in order)
        self.lower = np.array(self.model.lowerPositionLimit, float)
        self.upper = np.array(self.model.upperPositionLimit, float)
        self.velocity = np.array(self.model.velocityLimit, float)
        self.arms: dict[str, ArmIndex] = {}
        for arm in ARMS:
            jn = tuple(joint_name(arm, s) for s in ARM_JOINT_ORDER)
            ids = [self.model.getJointId(n) for n in jn]
            iq = np.array([self.model.joints[i].idx_q for i in ids])
            iv = np.array([self.model.joints[i].idx_v for i in ids])
            fq = np.array([self.model.joints[self.model.getJointId(f"gripper_{arm}_joint_{s}")].idx_q for s in "rl"])
            self.arms[arm] = ArmIndex(arm, jn, iq, iv, fq, self.model.getFrameId(f"gripper_{arm}_tcp"),
                                      self.lower[iq].copy(), self.upper[iq].copy(), self.velocity[iv].copy())

    @property
    def nq(self) -> int:
        return int(self.model.nq)

    @cached_property
    def home(self) -> np.ndarray:
        """The rest posture, inside the limits, fingers open: `[nq]` rad/m (tool points 0.35 m ahead of
        the body, 0.2 m to each side, 0.15 m up, pointing down)."""
        q = np.zeros(self.nq)
        # Found by IK: each tool point 0.35 m ahead of the body, 0.2 m to its side, 0.15 m up, pointing
        # down, the solution farthest from the joint stops (chain order 1, 2, 7, 3, 4, 5, 6).
        q[self.arms["r"].idx_q] = HOME_R
        q[self.arms["l"].idx_q] = HOME_L
        for a in self.arms.values():
            q[a.finger_idx_q] = FINGER_TRAVEL
        return np.clip(q, self.lower, self.upper)

    def tcp(self, q: np.ndarray, arm: str) -> tuple[np.ndarray, np.ndarray]:
        """Tool point of `arm` at `q [nq]`: position `[3]` m and rotation `[3, 3]` (world frame)."""
        import pinocchio as pin

        pin.forwardKinematics(self.model, self.data, np.asarray(q, float))
        m = pin.updateFramePlacement(self.model, self.data, self.arms[arm].tcp_frame)
        return m.translation.copy(), m.rotation.copy()

    def tcp_positions(self, q: np.ndarray) -> np.ndarray:
        """Tool points of both arms for configurations `q [..., nq]`: `[..., 2, 3]` m (arm 0 right, 1 left)."""
        import pinocchio as pin

        q = np.asarray(q, float)
        flat = q.reshape(-1, self.nq)
        out = np.empty((len(flat), len(ARMS), 3))
        for i, qi in enumerate(flat):
            pin.forwardKinematics(self.model, self.data, qi)
            for k, arm in enumerate(ARMS):
                out[i, k] = pin.updateFramePlacement(self.model, self.data, self.arms[arm].tcp_frame).translation
        return out.reshape(*q.shape[:-1], len(ARMS), 3)

    def frame_positions(self, q: np.ndarray, frames: list[str]) -> np.ndarray:
        """World positions of the named URDF links/frames at `q [nq]`: `[F, 3]` m."""
        import pinocchio as pin

        pin.forwardKinematics(self.model, self.data, np.asarray(q, float))
        pin.updateFramePlacements(self.model, self.data)
        return np.stack([self.data.oMf[self.model.getFrameId(f)].translation.copy() for f in frames])

    @cached_property
    def link_names(self) -> tuple[str, ...]:
        """The URDF links, world excluded, in model order."""
        import pinocchio as pin

        return tuple(f.name for f in self.model.frames if f.type == pin.FrameType.BODY and f.name != "world")

    def link_poses(self, q: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """World pose of every URDF link at `q [nq]`: `{link: (xyz [3] m, quaternion xyzw [4])}` (what a
        viewer needs to place the URDF's visuals as children of the world frame)."""
        import pinocchio as pin

        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        out = {}
        for name in self.link_names:
            m = self.data.oMf[self.model.getFrameId(name)]
            out[name] = (m.translation.copy(), pin.Quaternion(m.rotation).coeffs().copy())  # x, y, z, w
        return out

    def random_configuration(self, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
        """A uniform configuration inside the limits (shrunk by `margin` rad/m each side): `[nq]`."""
        lo, hi = self.lower + margin, self.upper - margin
        return rng.uniform(lo, hi)

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Whether each configuration of `q [..., nq]` is inside the position limits: `[...]` bool."""
        q = np.asarray(q, float)
        return ((q >= self.lower - tol) & (q <= self.upper + tol)).all(axis=-1)
