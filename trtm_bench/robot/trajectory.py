"""Gripper trajectories -> joint trajectories of both YuMi arms, with a report of what was not reached.

Every frame of the gripper programme is solved by `ArmIK`, warm-started from the previous frame's
solution (so the arm follows one continuous branch), with a search for the nearest solution only where
the warm start fails. The tool axis is asked to point down as a secondary task (a pinch grasp comes
from above; the position is what must be met) and the elbows are pushed outwards in the null space
(arms folded across each other collide). The first frame, which decides the branch, is tried from a few
distinct solutions (grasp pointing down, elbow furthest out first); where the followed branch still
runs into a joint stop and jumps, a backward pass from the branch after the jump often gives a
continuous trajectory (`_repair_jumps`). With two grippers and a collision checker the arms are
solved against each other: the second arm's branches are ranked by the frames at which they touch
the first arm's trajectory, then the first arm's against the second's (`_solve_assigned`); the
swapped arm assignment is tried when the first one fails or collides. Nothing is clipped: a frame
whose target is not reached keeps the best in-limit solution, is marked `ok = False` with its reason,
and `reached` holds where the gripper actually is (forward kinematics of `q`), so the cloth can be
re-simulated following the robot.

Time scaling: the programme's frames come every `frame_dt`; where a frame-to-frame joint step would
exceed a velocity limit (times `velocity_scale`), that step is stretched to the limit, so `t` is the
programme's own clock slowed down only where the arm needs it. A step that would need more than
`jump_ratio` times the limit is a branch switch of the IK (the joints jump between two solutions),
not a motion that tracks the gripper path; it is reported as a discontinuity.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trtm_bench.robot.ik import DOWN, ArmIK, IKOptions
from trtm_bench.robot.yumi import ARMS, FINGER_TRAVEL, YuMi


@dataclass(frozen=True)
class TrajectoryOptions:
    """How a gripper programme becomes a joint trajectory.

    ik: solver settings (no posture pull and a slow wrist correction: both would move the joints
    faster than the gripper asks); attempts: first-frame solutions followed to the end, the best kept
    (the search stops at one with nothing against it; on 167 replayed trial flings, 6 instead of 3
    left 4 instead of 7 with the arms touching and 10 instead of 17 with a joint jump; the replay,
    re-simulating the cloths included, took 398 s instead of 331 s);
    repairs: backward passes that try to remove an IK branch switch (see `_repair_jumps`);
    grasp_restarts: starts tried at the first frame and where a warm start fails;
    stretch_restarts: starts per frame inside a stretch of unreached frames (they rarely help);
    stretch_iter: Newton steps per frame inside such a stretch;
    velocity_scale: fraction of the joint velocity limits to plan for; jump_ratio: a step needing more
    than this times the limit is a discontinuity; max_grasp_tilt_deg: a grasp whose tool axis is further
    than this from straight down is reported; tol_report: a frame counts as reached within this, m.
    """

    ik: IKOptions = field(default_factory=lambda: IKOptions(posture_gain=0.0, soft_axis_rate=0.01, elbow_gain=0.02))
    attempts: int = 6
    repairs: int = 3
    grasp_restarts: int = 16
    stretch_restarts: int = 0
    stretch_iter: int = 8
    velocity_scale: float = 1.0
    jump_ratio: float = 10.0
    max_grasp_tilt_deg: float = 30.0
    tol_report: float = 1e-3


@dataclass
class TrajectoryReport:
    """Per-trial summary of a joint trajectory (JSON-ready through `metrics()`).

    ok: every frame reached, no discontinuity, no tilted grasp. unreached: frames not reached per
    gripper; reasons: counts of 'beyond_reach' / 'joint_limits' frames; max_pos_error_m: worst
    tool-point error; discontinuities: joint jumps; velocity_ratio: peak joint speed over its limit at
    the programme's own timing; time_scale: robot duration over programme duration; grasp_tilt_deg:
    tool axis from straight down at each gripper's first held frame; messages: one line per problem.
    """

    ok: bool
    arms: tuple[str, ...]
    n_frames: int
    unreached: list[int]
    reasons: dict[str, int]
    max_pos_error_m: float
    discontinuities: int
    velocity_ratio: float
    time_scale: float
    grasp_tilt_deg: list[float]
    messages: list[str] = field(default_factory=list)

    def metrics(self) -> dict[str, Any]:
        """Flat numbers for a trial's metrics table."""
        out: dict[str, Any] = {"robot_ok": bool(self.ok), "robot_arms": "".join(self.arms),
                               "robot_unreached_frames": int(sum(self.unreached)),
                               "robot_beyond_reach_frames": int(self.reasons.get("beyond_reach", 0)),
                               "robot_joint_limit_frames": int(self.reasons.get("joint_limits", 0)),
                               "robot_max_pos_error_m": float(self.max_pos_error_m),
                               "robot_discontinuities": int(self.discontinuities),
                               "robot_velocity_ratio": float(self.velocity_ratio),
                               "robot_time_scale": float(self.time_scale),
                               "robot_max_grasp_tilt_deg": float(max(self.grasp_tilt_deg, default=0.0))}
        return out


@dataclass
class JointTrajectory:
    """Joint trajectory of both arms following a gripper programme.

    Shapes (T frames, G grippers, nq = `YuMi.nq`):
        q: `[T, nq]` rad (arm joints) and m (fingers), in `YuMi.joint_names` order, inside the limits.
        t: `[T]` s, time-scaled to the velocity limits; t_programme: `[T]` s, the programme's own clock.
        target: `[T, G, 3]` m, the asked gripper points; reached: `[T, G, 3]` m, forward kinematics of q.
        ok: `[T, G]` bool, reached within `tol_report`; pos_error: `[T, G]` m; tilt: `[T, G]` rad from down.
        arms: `[G]` the arm ('r' or 'l') that carries each gripper; joint_names: `[nq]`.
        reasons: `[T][G]` '' where reached, else 'beyond_reach' or 'joint_limits'.
        collisions: the checker's report along q (`trtm_bench.robot.check.CollisionReport`), or None.
    """

    q: np.ndarray
    t: np.ndarray
    t_programme: np.ndarray
    target: np.ndarray
    reached: np.ndarray
    ok: np.ndarray
    pos_error: np.ndarray
    tilt: np.ndarray
    arms: tuple[str, ...]
    joint_names: tuple[str, ...]
    reasons: list[list[str]]
    report: TrajectoryReport
    collisions: Any = None  # a `trtm_bench.robot.check.CollisionReport` when a checker was given

    @property
    def n_frames(self) -> int:
        return int(self.q.shape[0])

    def joint_velocities(self) -> np.ndarray:
        """Finite-difference joint velocities on the time-scaled clock: `[T - 1, nq]` rad/s."""
        return np.diff(self.q, axis=0) / np.maximum(np.diff(self.t), 1e-12)[:, None]


def default_arms(first_points: np.ndarray) -> tuple[str, ...]:
    """Arm per gripper from where they start: the gripper furthest to -y goes to the right arm."""
    g = len(first_points)
    if g == 1:
        return ("r",) if first_points[0, 1] <= 0 else ("l",)
    if g == 2:
        return ("r", "l") if first_points[0, 1] <= first_points[1, 1] else ("l", "r")
    raise ValueError(f"solve_trajectory: the YuMi has two arms, got {g} grippers")


def order_fling_picks(robot: YuMi, pick_a: np.ndarray, pick_b: np.ndarray,
                      centre_xy: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """The two pick points in the order for `trtm_bench.cloth.actions.fling` whose pull-back stroke
    heads towards the robot (the stroke lays the cloth along -normal, normal = z x (b - a)); the
    other order lays it away from the robot, mostly out of reach."""
    a, b = np.asarray(pick_a, float), np.asarray(pick_b, float)
    axis = (b - a)[:2]
    normal = np.array([-axis[1], axis[0]])
    to_robot = np.asarray(robot.base_xyz[:2]) - np.asarray(centre_xy, float)
    return (a, b) if float(-normal @ to_robot) >= 0 else (b, a)


def _solve_arm(ik: ArmIK, targets: np.ndarray, opts: TrajectoryOptions, q_first: np.ndarray, frame_dt: float):
    """Warm-started IK along `targets [T, 3]` from the first frame's solution `q_first [7]`:
    q `[T, 7]`, ok/pos error/tilt `[T]`, reasons `[T]`."""
    n = len(targets)
    q = np.empty((n, 7))
    ok = np.zeros(n, bool)
    err = np.zeros(n)
    tilt = np.zeros(n)
    reasons = [""] * n
    prev = np.asarray(q_first, float)
    stretch_reason = ""
    for k in range(n):
        entering = k == 0 or ok[k - 1]
        # Inside a stretch of unreached frames the previous posture is already the closest the arm
        # gets: a few steps follow the target along.
        res = ik.solve(targets[k], q0=prev, soft_axis=DOWN, restarts=0, classify=False,
                       max_iter=None if entering else opts.stretch_iter)
        if not res.ok and entering:  # the wrist task may have steered into a corner: position alone
            res = ik.solve(targets[k], q0=prev, restarts=0, classify=False)
        if not res.ok:
            # Inside a stretch of unreached frames the arm stays as close as it gets (warm start above);
            # a new search is made where the stretch begins, and sparsely inside it.
            starts = opts.grasp_restarts if entering else opts.stretch_restarts
            if starts:
                res_near = ik.solve_near(targets[k], prev, soft_axis=DOWN, starts=starts,
                                         near=opts.jump_ratio * frame_dt)
                if res_near.ok or res_near.pos_error < res.pos_error - 1e-3:
                    res = res_near
        q[k], err[k], tilt[k] = res.q, res.pos_error, res.axis_error
        ok[k] = res.pos_error <= opts.tol_report
        if not ok[k]:
            # One classification per stretch of unreached frames (they share a cause).
            if k == 0 or ok[k - 1] or not stretch_reason:
                stretch_reason = ik.classify(targets[k], None, res.q)
            reasons[k] = stretch_reason
        prev = res.q
    return q, ok, err, tilt, reasons


def _arm_rank(sol: tuple, vmax: np.ndarray, frame_dt: float, opts: TrajectoryOptions) -> tuple[int, int, int, float]:
    """Order of one arm's solutions: unreached frames, jumps between reached frames, a tilted grasp,
    then total slow-down."""
    ratio = _step_ratio(sol[0], vmax, frame_dt)
    tilted = int(np.degrees(sol[3][0]) > opts.max_grasp_tilt_deg)
    jumps = int(((ratio > opts.jump_ratio) & sol[1][:-1] & sol[1][1:]).sum())
    return (int((~sol[1]).sum()), jumps, tilted, float(np.maximum(ratio, 1).sum()))


def _repair_jumps(ik: ArmIK, targets: np.ndarray, opts: TrajectoryOptions, sol: tuple, vmax: np.ndarray,
                  frame_dt: float) -> tuple:
    """Remove IK branch switches by solving backwards: the branch the arm jumped to at frame k + 1 is
    followed from k back to the first frame, where the workspace is easy (over the cloth), and kept if
    the whole is better. A jump usually marks a stretch where the first branch runs into a joint stop."""
    for _ in range(opts.repairs):
        ratio = _step_ratio(sol[0], vmax, frame_dt)
        # Only jumps between reached frames: beside an unreached stretch the arm is lost anyway.
        jumps = np.flatnonzero((ratio > opts.jump_ratio) & sol[1][:-1] & sol[1][1:])
        if not jumps.size:
            break
        k = int(jumps[-1])
        # Back to the first frame, or to just after the last unreached frame before the jump.
        lost = np.flatnonzero(~sol[1][: k + 1])
        j = int(lost[-1]) + 1 if lost.size else 0
        back = _solve_arm(ik, targets[j: k + 1][::-1], opts, sol[0][k + 1], frame_dt)
        merged = tuple(np.concatenate([np.asarray(f)[:j], np.asarray(b)[::-1], np.asarray(f)[k + 1:]])
                       for b, f in zip(back[:4], sol[:4]))
        merged = (*merged, list(sol[4][:j]) + list(back[4][::-1]) + list(sol[4][k + 1:]))
        if _arm_rank(merged, vmax, frame_dt, opts) < _arm_rank(sol, vmax, frame_dt, opts):
            sol = merged
        else:
            break
    return sol


def _first_frames(ik: ArmIK, target: np.ndarray, q_rest: np.ndarray, opts: TrajectoryOptions) -> list[np.ndarray]:
    """Candidate solutions for the first frame, best first: pointing straight down where possible
    (a grasp from above), then with the elbow furthest out; distinct from each other."""
    found: list[tuple[float, np.ndarray]] = []
    starts = [q_rest] + [ik.rng.uniform(ik.arm.lower, ik.arm.upper) for _ in range(opts.grasp_restarts)]
    elbow = IKOptions(**{**ik.options.__dict__, "elbow_gain": 0.02})
    for s in starts:
        ik.options, plain = elbow, ik.options
        try:
            res = ik.solve(target, q0=s, axis=DOWN, restarts=0, classify=False)
        finally:
            ik.options = plain
        if not res.ok:
            res = ik.solve(target, q0=s, soft_axis=DOWN, restarts=0, classify=False)
        if res.pos_error > ik.options.tol_pos:
            continue
        if all(np.abs(res.q - f[1]).max() > 0.3 for f in found):
            found.append((res.axis_error, res.q))
    # Pointing down first, then elbows furthest out (arms folded across each other collide).
    found.sort(key=lambda f: (f[0] > np.radians(opts.max_grasp_tilt_deg), -ik.elbow_offset(f[1])))
    return [f[1] for f in found[: opts.attempts]] or [q_rest]


def solve_trajectory(robot: YuMi, gripper_positions: np.ndarray, frame_dt: float,
                     arms: Sequence[str] | None = None, active: np.ndarray | None = None,
                     options: TrajectoryOptions = TrajectoryOptions(), seed: int = 0,
                     checker: Any = None) -> JointTrajectory:
    """Joint trajectories that carry the grippers along `gripper_positions [T, G, 3]` (m, world; G = 1
    or 2, sampled every `frame_dt` s) with arm `arms[g]` per gripper (default: `default_arms`, then the
    swapped assignment if it reaches more frames). `active [T, G]` (default: all held) closes the
    fingers of a holding gripper and opens the rest. Unused arms stay at `robot.home`.
    `checker`: anything with `check_trajectory(q) -> CollisionReport` (a `check.BulletRobot`); its report
    is attached as `collisions` and counts when choosing the arm assignment.
    """
    pos = np.asarray(gripper_positions, float)
    if pos.ndim != 3 or pos.shape[2] != 3 or pos.shape[0] < 1:
        raise ValueError(f"solve_trajectory: gripper_positions must be [T, G, 3] with T >= 1, got {pos.shape}")
    if not np.isfinite(pos).all():
        raise ValueError("solve_trajectory: gripper_positions must be finite")
    if not frame_dt > 0:
        raise ValueError(f"solve_trajectory: frame_dt must be > 0, got {frame_dt}")
    n, g, _ = pos.shape
    act = np.ones((n, g), bool) if active is None else np.asarray(active, bool)
    if act.shape != (n, g):
        raise ValueError(f"solve_trajectory: active must be [{n}, {g}], got {act.shape}")
    if arms is not None:
        arms = tuple(arms)
        if len(arms) != g or any(a not in ARMS for a in arms) or len(set(arms)) != g:
            raise ValueError(f"solve_trajectory: arms must name {g} distinct arms of {ARMS}, got {arms}")
        return _checked(_solve_assigned(robot, pos, frame_dt, arms, act, options, seed, checker), checker)
    first = default_arms(pos[0])
    best = _checked(_solve_assigned(robot, pos, frame_dt, first, act, options, seed, checker), checker)
    if not best.report.ok or (best.collisions is not None and not best.collisions.ok):
        swapped = tuple("l" if a == "r" else "r" for a in first)
        other = _checked(_solve_assigned(robot, pos, frame_dt, swapped, act, options, seed, checker), checker)
        if _rank(other, options.max_grasp_tilt_deg) < _rank(best, options.max_grasp_tilt_deg):
            best = other
    return best


def _checked(jt: JointTrajectory, checker: Any) -> JointTrajectory:
    if checker is not None:
        jt.collisions = checker.check_trajectory(jt.q)
    return jt


def _rank(jt: JointTrajectory, max_tilt_deg: float) -> tuple[int, int, int, int]:
    """What makes one arm assignment better than another: fewer unreached frames, colliding frames
    (arms that hit each other are worse than a pause to reconfigure), jumps, tilted grasps (not
    speed: the swapped assignment crosses the arms, and is taken only when it does better on these)."""
    r = jt.report
    hits = 0 if jt.collisions is None else len(jt.collisions.table_frames) + len(jt.collisions.arm_frames)
    return (sum(r.unreached), hits, r.discontinuities, sum(d > max_tilt_deg for d in r.grasp_tilt_deg))


def _arm_candidates(robot: YuMi, ik: ArmIK, arm: str, targets: np.ndarray, opts: TrajectoryOptions,
                    frame_dt: float, hits: Any = None) -> list[tuple[tuple, tuple]]:
    """One arm's solutions along `targets [T, 3]`, one per first-frame branch, as `(rank, solution)`
    best first. The rank is `_arm_rank`'s; with `hits(solution) -> int` (frames touching the other
    arm) that count comes right after the unreached frames. The search stops at a solution with
    nothing against it, or when the target is out of reach whatever the branch."""
    a = robot.arms[arm]
    vmax = a.velocity * opts.velocity_scale
    found: list[tuple[tuple, tuple]] = []
    for q_first in _first_frames(ik, targets[0], robot.home[a.idx_q], opts):
        cand = _repair_jumps(ik, targets, opts, _solve_arm(ik, targets, opts, q_first, frame_dt), vmax, frame_dt)
        rank = _arm_rank(cand, vmax, frame_dt, opts)
        if hits is not None:
            rank = (rank[0], hits(cand), *rank[1:])
        found.append((rank, cand))
        if not any(rank[:-1]):
            break
        if rank[0] and all(r in ("", "beyond_reach") for r in cand[4]) and not any(rank[1:-1]):
            break  # out of reach whatever the branch: another first frame cannot help
    found.sort(key=lambda f: f[0])
    return found


def _solve_assigned(robot: YuMi, pos: np.ndarray, frame_dt: float, arms: tuple[str, ...], act: np.ndarray,
                    opts: TrajectoryOptions, seed: int, checker: Any = None) -> JointTrajectory:
    """Both arms along their grippers' paths. Without a `checker` each arm is solved on its own. With
    one (and two grippers) the branches are chosen together: the second arm's solutions are ranked by
    the frames at which they touch the first arm's trajectory (after unreached frames, before jumps
    and tilted grasps, as `_rank` orders assignments), and where the best still touches, the first
    arm's other branches are tried against it."""
    n, g, _ = pos.shape
    q = np.repeat(robot.home[None], n, axis=0)
    ok = np.zeros((n, g), bool)
    err = np.zeros((n, g))
    tilt = np.zeros((n, g))
    reasons = [[""] * g for _ in range(n)]
    for gi, arm in enumerate(arms):
        q[:, robot.arms[arm].finger_idx_q] = np.where(act[:, gi], 0.0, FINGER_TRAVEL)[:, None]
    iks = [ArmIK(robot, arm, opts.ik, seed=seed + gi) for gi, arm in enumerate(arms)]
    if checker is None or g != 2:
        chosen = [_arm_candidates(robot, iks[gi], arm, pos[:, gi], opts, frame_dt)[0][1] for gi, arm in enumerate(arms)]
    else:
        def touching(sol0: tuple, sol1: tuple) -> int:
            both = q.copy()
            both[:, robot.arms[arms[0]].idx_q] = sol0[0]
            both[:, robot.arms[arms[1]].idx_q] = sol1[0]
            return len(checker.arm_frames(both))

        def pair_rank(plain: tuple, ranked: tuple) -> tuple:
            """Unreached frames of both, touching frames, then both arms' jumps, tilted grasps, slow-down."""
            return (plain[0] + ranked[0], ranked[1], *(x + y for x, y in zip(plain[1:], ranked[2:])))

        rank0, sol0 = _arm_candidates(robot, iks[0], arms[0], pos[:, 0], opts, frame_dt)[0]
        rank1, sol1 = _arm_candidates(robot, iks[1], arms[1], pos[:, 1], opts, frame_dt,
                                      hits=lambda s: touching(sol0, s))[0]
        chosen, best = [sol0, sol1], pair_rank(rank0, rank1)
        if rank1[1]:  # still touching: the first arm's branches, searched afresh, against the second's choice
            again = ArmIK(robot, arms[0], opts.ik, seed=seed)
            r0, s0 = _arm_candidates(robot, again, arms[0], pos[:, 0], opts, frame_dt,
                                     hits=lambda s: touching(s, sol1))[0]
            plain1 = (rank1[0], *rank1[2:])
            if pair_rank(plain1, r0) < best:
                chosen = [s0, sol1]
    for gi, arm in enumerate(arms):
        q[:, robot.arms[arm].idx_q], ok[:, gi], err[:, gi], tilt[:, gi], rs = chosen[gi]
        for k in range(n):
            reasons[k][gi] = rs[k]
    tcp = robot.tcp_positions(q)  # [T, 2, 3] in ARMS order
    reached = np.stack([tcp[:, ARMS.index(arm)] for arm in arms], axis=1)

    # Time scaling over the arm joints only (the fingers' travel is not part of the programme's timing).
    arm_idx = np.concatenate([robot.arms[a].idx_q for a in arms])
    vmax = robot.velocity[arm_idx] * opts.velocity_scale
    ratio = _step_ratio(q[:, arm_idx], vmax, frame_dt)
    t_prog = np.arange(n) * frame_dt
    t = np.concatenate([[0.0], np.cumsum(frame_dt * np.maximum(ratio, 1.0))])

    messages: list[str] = []
    unreached = [int((~ok[:, gi]).sum()) for gi in range(g)]
    counts: dict[str, int] = {}
    for gi, arm in enumerate(arms):
        k = 0
        while k < n:
            if ok[k, gi]:
                k += 1
                continue
            j = k
            while j + 1 < n and not ok[j + 1, gi]:
                j += 1
            why = reasons[k][gi]
            counts[why] = counts.get(why, 0) + (j - k + 1)
            messages.append(f"gripper {gi} (arm {arm}): frames {k}-{j} unreached ({why}), "
                            f"worst {1000 * err[k:j + 1, gi].max():.1f} mm")
            k = j + 1
    jumps = np.flatnonzero(ratio > opts.jump_ratio)
    for k in jumps:
        messages.append(f"frames {k}-{k + 1}: joint jump {ratio[k]:.0f}x the velocity limit (IK branch switch)")
    grasp_tilt = []
    for gi in range(g):
        held = np.flatnonzero(act[:, gi])
        if held.size:
            deg = float(np.degrees(tilt[held[0], gi]))
            grasp_tilt.append(deg)
            if deg > opts.max_grasp_tilt_deg:
                messages.append(f"gripper {gi} (arm {arms[gi]}): grasp at frame {held[0]} tilted {deg:.0f} deg "
                                f"from straight down")
    report = TrajectoryReport(
        ok=bool(ok.all()) and jumps.size == 0 and all(d <= opts.max_grasp_tilt_deg for d in grasp_tilt),
        arms=arms, n_frames=n, unreached=unreached, reasons=counts,
        max_pos_error_m=float(err.max()), discontinuities=int(jumps.size),
        velocity_ratio=float(ratio.max()) if ratio.size else 0.0,
        time_scale=float(t[-1] / t_prog[-1]) if n > 1 else 1.0,
        grasp_tilt_deg=grasp_tilt, messages=messages)
    return JointTrajectory(q, t, t_prog, pos.copy(), reached, ok, err, tilt, arms, robot.joint_names, reasons, report)


def _step_ratio(q: np.ndarray, vmax: np.ndarray, frame_dt: float) -> np.ndarray:
    """Per frame step `[T - 1]`: the largest joint speed over its limit if the step took `frame_dt`."""
    if len(q) < 2:
        return np.zeros(0)
    return (np.abs(np.diff(q, axis=0)) / (vmax * frame_dt)).max(axis=1)


def solve_gripper_trajectory(robot: YuMi, trajectory, index: int = 0, arms: Sequence[str] | None = None,
                             options: TrajectoryOptions = TrajectoryOptions(), seed: int = 0,
                             checker: Any = None) -> JointTrajectory:
    """`solve_trajectory` for cloth `index` of a `trtm_bench.cloth.trajectory.GripperTrajectory`, over its
    own programme (`lengths[index]` frames)."""
    b = trajectory.batch_size
    if not 0 <= index < b:
        raise ValueError(f"solve_gripper_trajectory: index must be in [0, {b}), got {index}")
    n = int(trajectory.lengths[index])
    pos = np.transpose(trajectory.positions[index, :, :n], (1, 0, 2))
    act = trajectory.active[index, :, :n].T
    return solve_trajectory(robot, pos, trajectory.frame_dt, arms=arms, active=act, options=options, seed=seed,
                            checker=checker)


def solve_gripper_trajectories(robot: YuMi, trajectory, arms: Sequence[str] | None = None,
                               options: TrajectoryOptions = TrajectoryOptions(), seed: int = 0,
                               checker: Any = None) -> list[JointTrajectory]:
    """`solve_gripper_trajectory` for every cloth of a batch (cloth b seeded `seed + b`)."""
    from tqdm import tqdm

    return [solve_gripper_trajectory(robot, trajectory, b, arms=arms, options=options, seed=seed + b, checker=checker)
            for b in tqdm(range(trajectory.batch_size), desc="robot IK", unit="cloth", disable=None, leave=False)]


def reached_gripper_trajectory(trajectory, solutions: Sequence[JointTrajectory], retime: bool = False):
    """The cloth programme with each gripper moved to where the robot actually takes it.

    `solutions[b]` is the joint trajectory of cloth b. With `retime`, frames are resampled on the robot's
    time-scaled clock (`JointTrajectory.t`) at the programme's `frame_dt`, so the cloth also feels the
    slower motion; the result may then be longer than the input (padded as `GripperTrajectory.stack` does).
    """
    from trtm_bench.cloth.trajectory import GripperTrajectory

    if len(solutions) != trajectory.batch_size:
        raise ValueError(f"reached_gripper_trajectory: expected {trajectory.batch_size} solutions, "
                         f"got {len(solutions)}")
    items = []
    for b, jt in enumerate(solutions):
        n = int(trajectory.lengths[b])
        if jt.n_frames != n:
            raise ValueError(f"reached_gripper_trajectory: cloth {b} has {n} frames, its solution {jt.n_frames}")
        reached = np.transpose(jt.reached, (1, 0, 2))  # [G, T, 3]
        active = trajectory.active[b, :, :n]
        if retime and n > 1:
            m = int(np.floor(jt.t[-1] / trajectory.frame_dt + 1e-9)) + 1
            ts = np.arange(m) * trajectory.frame_dt
            reached = np.stack([np.stack([np.interp(ts, jt.t, reached[gi, :, c]) for c in range(3)], axis=1)
                                for gi in range(len(reached))])
            src = np.clip(np.searchsorted(jt.t, ts, side="right") - 1, 0, n - 1)
            active = active[:, src]
        items.append(GripperTrajectory(reached[None], active[None], trajectory.vertices[b:b + 1],
                                       trajectory.frame_dt, trajectory.settle_frames[b:b + 1]))
    return GripperTrajectory.stack(items)
