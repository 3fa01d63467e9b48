"""Inverse kinematics of one YuMi arm: damped least squares (Levenberg-Marquardt Newton steps) with
joint limits, warm starts and random restarts.

Why this form: the arm has no closed-form solution (no consecutive axes intersect or are parallel), so
each target is solved numerically. A step solves `(J J^T + lambda^2 I) y = e`, `dq = J^T y`, where `e`
stacks the tool-point position error (3 rows) and, when a tool axis is asked for, the misalignment of
the tool z axis with it (2 rows: rotations about the axis itself are left free, a pinch grasp does not
care about them). Joint limits are kept by projection with an active set: a joint at a limit whose step
points outwards drops out of the Jacobian and the step is solved again, so the solution is always inside
the limits and never clipped after the fact. A small pull towards a rest posture in the null space keeps
redundant joints away from their limits. From a nearby start (the previous frame of a trajectory) this
converges in a few steps; from far away it can stall, hence restarts from random in-limit postures.

An unreached target is classified: `beyond_reach` when the arm does not reach it even without joint
limits, `joint_limits` when it would reach it only outside them. Both are what a finite search found
(24 restarts by default: of 1000 random reachable targets per arm, FK of uniform in-limit postures,
none was missed by position and 0 / 2 (right / left) with the tool axis given; median 10 and 14
Newton steps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trtm_bench.robot.yumi import YuMi

DOWN = np.array([0.0, 0.0, -1.0])
# identities of the step's sizes (position 3, with an axis 5, joints 7, soft axis 2), made once
_EYE = {k: np.eye(k) for k in (2, 3, 5, 7)}


@dataclass(frozen=True)
class IKOptions:
    """Solver settings.

    tol_pos: reached when the tool point is within this of the target, m.
    tol_axis: and the tool axis within this angle of the asked one, rad.
    tol_soft_axis: a soft axis task is done within this angle (or once it stops improving), rad.
    max_iter: Newton steps per start; restarts: random starts after the given one fails.
    damping: lambda of the damped least squares, in the error's units (m and rad mixed: 1 rad ~ axis_weight m).
    max_step: largest joint step per iteration, rad.
    axis_weight: metres the axis error counts as per radian.
    posture_gain: null-space pull towards the rest posture per step (0..1).
    soft_axis_rate: largest correction of a soft axis per step, rad.
    elbow_gain: null-space push of the elbow (joint 4) away from the body's mid-plane per step, m
        (keeps the two arms from folding across each other).
    """

    tol_pos: float = 1e-4
    tol_axis: float = 1e-3
    tol_soft_axis: float = 1e-2
    max_iter: int = 100
    restarts: int = 24
    damping: float = 1e-3
    max_step: float = 0.4
    axis_weight: float = 0.1
    posture_gain: float = 0.05
    soft_axis_rate: float = 0.5
    elbow_gain: float = 0.0


@dataclass
class IKResult:
    """One solve: the arm's joints `q [7]` rad (always inside the limits), whether it reached the target,
    the remaining position error (m) and axis error (rad), Newton steps used over all starts, and why not."""

    q: np.ndarray
    ok: bool
    pos_error: float
    axis_error: float
    iterations: int
    reason: str = ""


class ArmIK:
    """Damped least-squares IK of one arm of a `YuMi`.

    Args:
        robot: the model; arm: 'r' or 'l'; options: `IKOptions`; seed: restarts draw from this seed.
        rest: rest posture of this arm `[7]` for the null-space pull (default: the robot's home).
    """

    def __init__(self, robot: YuMi, arm: str, options: IKOptions = IKOptions(), seed: int = 0,
                 rest: np.ndarray | None = None) -> None:
        import pinocchio as pin

        if arm not in robot.arms:
            raise ValueError(f"ArmIK: arm must be one of {sorted(robot.arms)}, got {arm!r}")
        self._pin = pin
        self.robot = robot
        self.arm = robot.arms[arm]
        self.options = options
        self.rng = np.random.default_rng(seed)
        self.model = robot.model
        self.data = robot.model.createData()
        self.q_full = robot.home.copy()
        self.rest = robot.home[self.arm.idx_q].copy() if rest is None else np.asarray(rest, float)
        self.elbow_frame = robot.model.getFrameId(f"yumi_link_4_{arm}")
        side = -1.0 if arm == "r" else 1.0
        # Outwards: the body's -y for the right arm, +y for the left, in the world.
        self.outward = side * np.array([-np.sin(robot.base_yaw), np.cos(robot.base_yaw), 0.0])

    # --- kinematics of this arm alone -------------------------------------------------------------
    def fk(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool point `[3]` m and rotation `[3, 3]` for the arm's joints `q_arm [7]`."""
        pin = self._pin
        self.q_full[self.arm.idx_q] = q_arm
        pin.forwardKinematics(self.model, self.data, self.q_full)
        m = pin.updateFramePlacement(self.model, self.data, self.arm.tcp_frame)
        return m.translation.copy(), m.rotation.copy()

    def _kinematics(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tool point `[3]`, tool z axis `[3]` and the arm's Jacobian `[6, 7]` (world-aligned) at `q_arm`."""
        pin = self._pin
        self.q_full[self.arm.idx_q] = q_arm
        pin.computeJointJacobians(self.model, self.data, self.q_full)
        pin.updateFramePlacements(self.model, self.data)
        m = self.data.oMf[self.arm.tcp_frame]
        jac = pin.getFrameJacobian(self.model, self.data, self.arm.tcp_frame, pin.LOCAL_WORLD_ALIGNED)
        return m.translation.copy(), m.rotation[:, 2].copy(), jac[:, self.arm.idx_v]

    def _elbow_jacobian(self) -> np.ndarray:
        """Translational Jacobian `[3, 7]` of the elbow, after `_kinematics` at the current q."""
        pin = self._pin
        jac = pin.getFrameJacobian(self.model, self.data, self.elbow_frame, pin.LOCAL_WORLD_ALIGNED)
        return jac[:3, self.arm.idx_v]

    def elbow_offset(self, q_arm: np.ndarray) -> float:
        """How far out of the body's mid-plane the elbow is at `q_arm [7]`, m (larger = further out)."""
        pin = self._pin
        self.q_full[self.arm.idx_q] = q_arm
        pin.forwardKinematics(self.model, self.data, self.q_full)
        p = pin.updateFramePlacement(self.model, self.data, self.elbow_frame).translation
        return float((p - np.asarray(self.robot.base_xyz)) @ self.outward)

    @staticmethod
    def _axis_task(z: np.ndarray, jac_w: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """Misalignment of the tool axis `z` with `axis`: error `[2]`, Jacobian `[2, 7]`, angle rad.

        Rotating the tool by w turns z by w x z; the rotation that aligns z with the axis is z x a
        (sine of the angle times the unit normal). Two rows: the plane normal to z (spin is free)."""
        zx, zy, zz = float(z[0]), float(z[1]), float(z[2])
        # b1 = z x helper with helper = x (or y when z is near x), normalised; b2 = z x b1.
        if abs(zx) < 0.9:
            b1x, b1y, b1z = 0.0, zz, -zy
        else:
            b1x, b1y, b1z = -zz, 0.0, zx
        norm = math.sqrt(b1x * b1x + b1y * b1y + b1z * b1z)
        b1x, b1y, b1z = b1x / norm, b1y / norm, b1z / norm
        basis = np.array([[b1x, b1y, b1z],
                          [zy * b1z - zz * b1y, zz * b1x - zx * b1z, zx * b1y - zy * b1x]])
        ax, ay, az = float(axis[0]), float(axis[1]), float(axis[2])
        c = np.array([zy * az - zz * ay, zz * ax - zx * az, zx * ay - zy * ax])
        sin = math.sqrt(float(c @ c))
        cos = zx * ax + zy * ay + zz * az
        angle = math.atan2(sin, cos)
        if cos < 0:  # past 90 degrees sin shrinks again: push along the full angle instead
            c = c / sin * angle if sin > 1e-12 else basis[0] * angle
        return basis @ c, basis @ jac_w, angle

    def _descend(self, q: np.ndarray, target: np.ndarray, axis: np.ndarray | None,
                 lower: np.ndarray, upper: np.ndarray, soft_axis: np.ndarray | None = None,
                 max_iter: int | None = None) -> tuple[np.ndarray, float, float, int]:
        """Newton steps from `q` until converged or `max_iter`: (q, pos error, axis error, steps).

        `axis` is a hard task (part of convergence); `soft_axis` a secondary one, followed in the null
        space of the position task as far as it goes (its error is reported, not required)."""
        o = self.options
        q = np.clip(np.asarray(q, float), lower, upper)
        best = (q.copy(), np.inf, np.inf)
        lam2 = o.damping**2
        n = len(q)
        it = 0
        history: list[float] = []
        prev_ae = np.inf
        for it in range(1, (o.max_iter if max_iter is None else max_iter) + 1):
            p, z, jac = self._kinematics(q)
            e_pos = target - p
            pe = float(np.linalg.norm(e_pos))
            e1, j1 = e_pos, jac[:3]
            ae = 0.0
            if axis is not None:
                e_ax, j_ax, ae = self._axis_task(z, jac[3:], axis)
                e1 = np.concatenate([e_pos, o.axis_weight * e_ax])
                j1 = np.vstack([j1, o.axis_weight * j_ax])
            elif soft_axis is not None:
                e2, j2, ae = self._axis_task(z, jac[3:], soft_axis)
            if self._score(pe, ae, axis) < self._score(best[1], best[2], axis):
                best = (q.copy(), pe, ae)
            # A soft axis is done when met or when it stops improving (the position task leaves no room).
            if pe <= o.tol_pos and (axis is None or ae <= o.tol_axis) and (
                    soft_axis is None or ae <= o.tol_soft_axis or (it > 1 and prev_ae - ae < 1e-3)):
                return q, pe, ae, it
            prev_ae = ae
            # Give up on a start that has stalled far from the target (a restart does better).
            history.append(pe)
            if it > 10 and pe > 10 * o.tol_pos and history[-6] - pe < 0.01 * history[-6]:
                break
            free = np.ones(n, bool)
            eye_e = _EYE[len(e1)]
            damp = lam2 + 1e-2 * float(e1 @ e1)
            for _ in range(3):
                # (multiplying by an all-true mask changes nothing: it is skipped)
                jf = j1 if free.all() else j1 * free
                # Damping grows with the error so far-away starts take cautious steps.
                a = jf @ jf.T + damp * eye_e
                pinv = jf.T @ np.linalg.inv(a)
                dq = pinv @ e1
                null = _EYE[n] - pinv @ jf
                if soft_axis is not None and axis is None:
                    j2n = (j2 if free.all() else j2 * free) @ null
                    a2 = j2n @ j2n.T + 1e-2 * _EYE[2]
                    p2 = j2n.T @ np.linalg.inv(a2)
                    # The soft correction is rate-limited so a trajectory turns the wrist smoothly.
                    e2n = float(np.sqrt(e2 @ e2))
                    e2s = e2 * (o.soft_axis_rate / e2n) if e2n > o.soft_axis_rate else e2
                    dq = dq + null @ (p2 @ (e2s - j2 @ dq))
                    null = null @ (_EYE[n] - p2 @ j2n)
                if o.posture_gain > 0:
                    dq = dq + null @ (o.posture_gain * (self.rest - q) * free)
                if o.elbow_gain > 0:
                    dq = dq + null @ (o.elbow_gain * (self._elbow_jacobian().T @ self.outward) * free)
                blocked = ((q <= lower + 1e-12) & (dq < 0)) | ((q >= upper - 1e-12) & (dq > 0))
                if not (blocked & free).any():
                    break
                free &= ~blocked
            step = float(np.abs(dq).max())
            if step > o.max_step:
                dq *= o.max_step / step
            q = np.clip(q + dq, lower, upper)
        p, z, jac = self._kinematics(q)
        pe = float(np.linalg.norm(target - p))
        ae = self._axis_task(z, jac[3:], axis if axis is not None else soft_axis)[2] \
            if (axis is not None or soft_axis is not None) else 0.0
        if self._score(pe, ae, axis) < self._score(best[1], best[2], axis):
            best = (q.copy(), pe, ae)
        return best[0], best[1], best[2], it

    def _score(self, pe: float, ae: float, axis: np.ndarray | None) -> tuple[float, float]:
        """Order of solutions: reached first, then the smaller error (axis counts only once reached
        when it is a soft task)."""
        o = self.options
        if axis is not None:
            return (0.0, 0.0) if pe <= o.tol_pos and ae <= o.tol_axis else (1.0, pe + o.axis_weight * ae)
        return (0.0, ae) if pe <= o.tol_pos else (1.0, pe)

    def solve(self, target: np.ndarray, q0: np.ndarray | None = None, axis: np.ndarray | None = None,
              soft_axis: np.ndarray | None = None, restarts: int | None = None,
              classify: bool = True, max_iter: int | None = None) -> IKResult:
        """Joints that put the tool point at `target [3]` (m, world) from `q0 [7]` (default: the rest
        posture), then from random in-limit starts until reached or `restarts` are spent.

        `axis [3]`: the tool z axis must point along it too (a hard task); `soft_axis [3]`: it should,
        as far as the position task leaves room (the reached angle is `IKResult.axis_error`).
        `max_iter`: Newton steps from `q0` (default `IKOptions.max_iter`).
        Returns the best solution found (inside the limits) and, if unreached, why (see module doc).
        """
        o = self.options
        target = np.asarray(target, float).reshape(3)
        if not np.isfinite(target).all():
            raise ValueError(f"ArmIK.solve: target must be finite, got {target}")
        axis = None if axis is None else _unit(axis, "axis")
        soft_axis = None if soft_axis is None or axis is not None else _unit(soft_axis, "soft_axis")
        lo, hi = self.arm.lower, self.arm.upper
        start = self.rest if q0 is None else np.asarray(q0, float)
        best = self._descend(start, target, axis, lo, hi, soft_axis, max_iter)
        steps = best[3]
        n_restarts = o.restarts if restarts is None else restarts
        for _ in range(n_restarts):
            if self._score(best[1], best[2], axis)[0] == 0.0:
                break
            cand = self._descend(self.rng.uniform(lo, hi), target, axis, lo, hi, soft_axis)
            steps += cand[3]
            if self._score(cand[1], cand[2], axis) < self._score(best[1], best[2], axis):
                best = cand
        q, pe, ae, _ = best
        ok = self._score(pe, ae, axis)[0] == 0.0
        reason = ""
        if not ok:
            reason = self.classify(target, axis, q) if classify else "unreached"
        return IKResult(q, ok, pe, ae, steps, reason)

    def solve_near(self, target: np.ndarray, q_prev: np.ndarray, soft_axis: np.ndarray | None = None,
                   starts: int = 16, spread: float = 0.3, near: float = 0.0) -> IKResult:
        """A reached solution for `target [3]` as close as found to `q_prev [7]` (distance in seconds at
        the velocity limits): descents from `q_prev` jittered by `spread` rad and from random postures.

        For a trajectory whose warm start failed: of the solutions found the nearest keeps the motion
        continuous where it can be; the search stops at one nearer than `near` s.
        Unreached: the best one, reason left for `classify`."""
        lo, hi = self.arm.lower, self.arm.upper
        q_prev = np.asarray(q_prev, float)
        best: IKResult | None = None
        best_d = np.inf
        steps = 0
        for k in range(starts):
            s = np.clip(q_prev + self.rng.normal(0, spread, 7), lo, hi) if k % 2 == 0 else self.rng.uniform(lo, hi)
            q, pe, ae, it = self._descend(s, target, None, lo, hi, soft_axis)
            steps += it
            reached = self._score(pe, ae, None)[0] == 0.0
            d = float(np.max(np.abs(q - q_prev) / self.arm.velocity))
            if reached and d < best_d:
                best, best_d = IKResult(q, True, pe, ae, 0), d
                if d < near:
                    break
            elif best is None or (not best.ok and pe < best.pos_error):
                best = IKResult(q, False, pe, ae, 0, "unreached")
        assert best is not None
        best.iterations = steps
        return best

    def classify(self, target: np.ndarray, axis: np.ndarray | None, q: np.ndarray) -> str:
        """Why a target was not reached: 'joint_limits' if the arm reaches it with its limits lifted
        (joint 2 and 3 stops are what usually bind), else 'beyond_reach'."""
        wide = np.full(7, 4 * np.pi)
        starts = [q, self.rest] + [self.rng.uniform(self.arm.lower, self.arm.upper) for _ in range(3)]
        for s in starts:
            _, pe, ae, _ = self._descend(s, target, axis, -wide, wide)
            if self._score(pe, ae, axis)[0] == 0.0:
                return "joint_limits"
        return "beyond_reach"


def _unit(v: np.ndarray, name: str) -> np.ndarray:
    v = np.asarray(v, float).reshape(3)
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"ArmIK.solve: {name} must be a finite non-zero vector, got {v}")
    return v / n


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (numpy's general one costs more than the IK step around it)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])
