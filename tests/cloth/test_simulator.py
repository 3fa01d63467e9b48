from __future__ import annotations

import numpy as np
import pytest

from trtm_bench.bench.episodes import drop_episode, fold_episode
from trtm_bench.cloth import actions
from trtm_bench.cloth.health import count_crossings, edge_strain, min_separation
from trtm_bench.cloth.params import ClothParams, StepParams
from trtm_bench.cloth.simulator import ClothSimulator
from trtm_bench.cloth.tiers import health_reasons, simulate_tier
from trtm_bench.cloth.trajectory import GripperTrajectory


def hold(sim, x, vertices, frames, settle=0):
    """A programme holding `vertices` (one gripper each) where they are for `frames` frames."""
    pos = np.stack([np.repeat(x[0, v][None], frames, 0) for v in vertices])[None]
    return GripperTrajectory(pos, np.ones((1, len(vertices), frames), bool),
                             np.array([[[v] for v in vertices]]), settle_frames=settle)


def kinetic_energy(sim, v):
    return 0.5 * float((sim.masses[:, None] * v**2).sum())


def test_rest_state_is_exact(small_square):
    sim = ClothSimulator(small_square)
    x0 = sim.rest_state(1)
    empty = GripperTrajectory(np.zeros((1, 0, 0, 3)), np.zeros((1, 0, 0), bool), np.zeros((1, 0, 1), np.int64),
                              settle_frames=120)
    r = sim.run(x0, empty)
    assert r.ok.all()
    # The compiled kernel keeps its lanes in float32: the rest state stays exactly where it was rounded.
    ref = x0.astype(np.float32) if sim.backend == "kernel" else x0
    assert np.abs(r.vertices - ref).max() < 1e-9
    assert np.abs(r.velocities).max() < 1e-6


def test_hanging_cloth_strain_stays_small(small_square):
    sim = ClothSimulator(small_square)
    x0 = sim.rest_state(1, height=0.4)
    t = small_square
    r = sim.run(x0, hold(sim, x0, [int(t.corners[2]), int(t.corners[3])], 240))
    strain = edge_strain(r.vertices[0], t)
    assert r.ok.all()
    assert strain.max() < 0.03, strain.max()
    # it really hangs: the free edge fell by about the cloth's side
    assert x0[0, :, 2].mean() - r.vertices[0, :, 2].mean() > 0.3 * t.size_y


def test_energy_decays_after_release(small_square):
    sim = ClothSimulator(small_square, settle_dist=0)
    ep = drop_episode(small_square, height=0.15, hold_s=0.1, settle_s=0.0)
    energies = []
    x, v = ep.initial_vertices[None], None
    r = sim.run(x, ep.trajectory)
    x, v = r.vertices, r.velocities
    free = GripperTrajectory(np.zeros((1, 0, 0, 3)), np.zeros((1, 0, 0), bool), np.zeros((1, 0, 1), np.int64),
                             settle_frames=24)
    for _ in range(16):
        r = sim.run(x, free, velocities=v)
        x, v = r.vertices, r.velocities
        energies.append(kinetic_energy(sim, v[0]))
    peak = int(np.argmax(energies))
    assert max(energies) > 1e-4
    assert energies[-1] < 0.02 * max(energies)
    assert energies[-1] <= energies[peak + 2] < energies[peak]


def test_two_fold_keeps_layers_apart():
    from trtm_bench.cloth.templates import square

    t = square()
    sim = ClothSimulator(t)
    batch = simulate_tier(sim, "fold", [0])
    x = batch.vertices[0]
    assert min_separation(x, t, rings=2) >= sim.params.thickness / 2
    assert x[:, 2].min() >= sim.params.table_height
    assert count_crossings(x, t.faces) == 0
    # it is folded: some vertex lies on top of another layer
    assert x[:, 2].max() > 1.5 * sim.params.thickness


def test_fold_episode_lands_corner_on_corner():
    from trtm_bench.cloth.templates import square

    t = square()
    sim = ClothSimulator(t)
    ep = fold_episode(t)
    r = sim.run(ep.initial_vertices[None], ep.trajectory)
    x = r.vertices[0]
    assert np.linalg.norm(x[t.corners[0], :2] - ep.initial_vertices[t.corners[3], :2]) < 0.02
    assert count_crossings(x, t.faces) == 0


def test_same_seed_same_bytes_and_batch_equals_singles(small_square):
    sim = ClothSimulator(small_square)
    seeds = list(range(8))
    a = simulate_tier(sim, "drop", seeds)
    b = simulate_tier(sim, "drop", seeds)
    assert a.vertices.tobytes() == b.vertices.tobytes()
    singles = np.concatenate([simulate_tier(sim, "drop", [s]).vertices for s in seeds])
    assert singles.tobytes() == a.vertices.tobytes()


@pytest.mark.parametrize("params,step", [
    (ClothParams(), StepParams(frame_dt=0.05, substeps=1)),
    (ClothParams(stretch_stiffness=1e-3, shear_stiffness=1e12), StepParams()),
])
def test_forced_instability_is_caught(small_square, params, step):
    sim = ClothSimulator(small_square, params, step)
    ep = drop_episode(small_square, height=0.2, hold_s=0.1, settle_s=0.3)
    n = int(round(0.4 / step.frame_dt))
    pos = np.repeat(ep.initial_vertices[None, None, None, 12], n, axis=2)
    traj = GripperTrajectory(pos, np.ones((1, 1, n), bool), np.array([[[12]]]), step.frame_dt, n)
    r = sim.run(ep.initial_vertices[None], traj)
    assert not r.ok.any()
    assert health_reasons(r, small_square.faces, small_square)[0] in ("exploded", "non-finite")


def test_non_finite_state_is_reported(small_square):
    sim = ClothSimulator(small_square)
    x = sim.rest_state(1, height=0.1)
    v = np.zeros_like(x); v[0, 5, 2] = np.nan
    r = sim.run(x, hold(sim, x, [0], 10), velocities=v)
    assert r.status[0] == 1 and health_reasons(r, small_square.faces, small_square)[0] == "non-finite"


def test_drag_moves_grasped_vertex_along_trajectory(small_square, rng):
    t = small_square
    sim = ClothSimulator(t)
    x0 = sim.rest_state(1)
    traj, params = actions.sample_drag(x0[0], t, rng)
    grasp = traj.vertices[0, 0]
    start = x0[0, grasp[0]]
    # stop the programme while still held: the vertex is exactly at the gripper (offset 0)
    k = traj.n_frames // 2
    held = GripperTrajectory(traj.positions[:, :, :k], traj.active[:, :, :k], traj.vertices, settle_frames=0)
    r = sim.run(x0, held)
    offset = start - traj.positions[0, 0, 0]
    assert np.allclose(r.vertices[0, grasp[0]], traj.positions[0, 0, k - 1] + offset, atol=1e-12)
    full = sim.run(x0, traj)
    assert full.ok.all()
    moved = np.linalg.norm(full.vertices[0, grasp[0], :2] - start[:2])
    assert moved > 0.5 * params["distance_m"] - 0.05


def test_drop_lands_on_the_table(small_square, rng):
    t = small_square
    sim = ClothSimulator(t)
    x0 = sim.rest_state(1)
    traj, params = actions.sample_drop(x0[0], t, rng)
    r = sim.run(x0, traj)
    x = r.vertices[0]
    assert r.ok.all()
    floor = sim.params.table_height + sim.params.thickness / 2
    assert x[:, 2].min() >= floor - 1e-9
    assert x[:, 2].max() < 0.1
    assert np.abs(x[:, :2]).max() < 0.5
    assert health_reasons(r, t.faces, t) == [""]


def test_crossing_counter_on_a_pierced_triangle():
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.2, -1], [0.2, 0.2, 1], [5, 5, 5.0]])
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    assert count_crossings(verts, faces, np.array([[3, 4]])) == 1
    assert count_crossings(verts, faces, np.array([[3, 5]])) == 0
    from trtm_bench.cloth.templates import square

    t = square()
    assert count_crossings(t.vertices_rest, t.faces) == 0


def test_shirt_layers_stay_sewn_and_apart():
    from trtm_bench.cloth.templates import get_template

    t = get_template("shirt")
    sim = ClothSimulator(t)
    x = simulate_tier(sim, "drag", [0]).vertices[0]
    s = t.stitches
    gap = np.linalg.norm(x[s[:, 0]] - x[s[:, 1]], axis=1)
    assert np.abs(gap - t.layer_gap).max() < 0.5 * t.layer_gap
    assert min_separation(x, t) >= sim.params.thickness / 2
    assert count_crossings(x, t.faces, stitches=s) == 0


def test_sewn_vertices_count_as_one_point():
    # a layer-0 edge meeting a layer-1 triangle at a sewn vertex is a seam, not a crossing
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.2, -1], [0.2, 0.2, 1.0]])
    faces = np.array([[0, 1, 2]])
    edge = np.array([[3, 4]])
    assert count_crossings(verts, faces, edge) == 1
    assert count_crossings(verts, faces, edge, stitches=np.array([[0, 3]])) == 0


def test_fling_of_a_flat_cloth_through_adjacent_corners_stays_flat(small_square):
    from trtm_bench.manip.metrics import cloth_coverage

    t = small_square
    sim = ClothSimulator(t)
    flat = sim.rest_state(1)[0]
    traj, params = actions.fling(flat, t, flat[t.corners[0], :2], flat[t.corners[1], :2])
    assert traj.vertices.shape[1] == 2 and params["action"] == "fling"
    r = sim.run(flat[None], traj)
    assert health_reasons(r, t.faces, t) == [""]
    assert cloth_coverage(r.vertices[0], t) > 0.9


def test_pick_place_carries_the_point_to_the_place(small_square):
    t = small_square
    sim = ClothSimulator(t)
    flat = sim.rest_state(1)[0]
    place = flat[t.corners[0], :2] - 0.08   # drag the corner outwards: the cloth follows flat
    traj, params = actions.pick_place(flat, t, flat[t.corners[0], :2], place)
    r = sim.run(flat[None], traj)
    assert r.ok.all()
    assert np.linalg.norm(r.vertices[0, params["grasp_vertex"], :2] - place) < 0.02


def test_candidate_rebuilds_are_counted():
    from trtm_bench.cloth.templates import square

    t = square()
    ep = fold_episode(t)
    on = ClothSimulator(t).run(ep.initial_vertices[None], ep.trajectory)
    off = ClothSimulator(t, step=StepParams(self_collision=False)).run(ep.initial_vertices[None], ep.trajectory)
    assert 1 <= on.rebuilds[0] <= on.frames[0] * ClothSimulator(t).step.substeps
    assert off.rebuilds[0] == 0


def test_a_folded_cloth_carried_as_a_whole_keeps_its_candidate_list():
    """The candidate list follows motion relative to the cloth's common translation: a two-layer cloth
    held at every vertex and carried 0.3 m at 1 m/s needs no rebuild after the first (measured against
    its start, every vertex moves 4 mm a frame, over half the 12 mm skin within two frames)."""
    from trtm_bench.cloth.templates import square

    t = square()
    sim = ClothSimulator(t)
    ep = fold_episode(t)
    folded = sim.run(ep.initial_vertices[None], ep.trajectory)
    assert folded.max_contacts[0] > 0 and count_crossings(folded.vertices[0], t.faces) == 0
    n = 72  # 0.3 s
    path = np.zeros((1, 1, n, 3))
    path[0, 0, :, 0] = np.linspace(0.0, 0.3, n)
    every = np.arange(t.n_vertices, dtype=np.int64)[None, None]
    carry = GripperTrajectory(path, np.ones((1, 1, n), bool), every, sim.step.frame_dt, 0)
    moved = ClothSimulator(t, settle_dist=0.0).run(folded.vertices, carry)
    assert moved.ok.all() and moved.frames[0] == n
    np.testing.assert_allclose(moved.vertices[0] - folded.vertices[0], np.tile([0.3, 0.0, 0.0], (t.n_vertices, 1)),
                               atol=1e-9)
    assert moved.rebuilds[0] == 1


def test_with_strain_limit_is_the_same_simulator_with_another_threshold():
    from trtm_bench.cloth.templates import square

    sim = ClothSimulator(square(0.3, 5))
    other = sim.with_strain_limit(1.0)
    assert other.strain_limit == 1.0 and sim.strain_limit == 0.5
    assert other.params is sim.params and other.step is sim.step and other.template is sim.template
    # two grippers hold the ends of the first edge and pull it to 1.7 times its rest length
    x = sim.rest_state(1)
    dx = sim.template.spacing[0]
    t = 60
    pos = np.repeat(x[0, [0, 1]][None, :, None], t, axis=2)  # [1, 2, T, 3]
    pos[0, 1, :, 0] += np.linspace(0.0, 0.7 * dx, t)
    traj = GripperTrajectory(pos, np.ones((1, 2, t), bool), np.array([[[0], [1]]]))
    assert sim.run(x, traj).status[0] == 2 and other.run(x, traj).status[0] == 0


def _mixed_programmes(t, sim, n):
    """`n` cloths of one template, each under another kind of programme (other lengths, one or
    two grippers), from their own seeds."""
    xs, trajs = [], []
    kinds = ("drag", "fold", "drop", "fling", "pick_place")
    for k in range(n):
        rng = np.random.default_rng([11, k])
        x = sim.rest_state(1)[0]
        kind = kinds[k % len(kinds)]
        if kind == "drag":
            traj, _ = actions.sample_drag(x, t, rng)
        elif kind == "fold":
            traj, _ = actions.sample_fold(x, t, rng, thickness=sim.params.thickness)
        elif kind == "drop":
            traj, _ = actions.sample_drop(x, t, rng)
        elif kind == "fling":
            traj, _ = actions.fling(x, t, x[t.corners[0], :2], x[t.corners[2], :2])
        else:
            traj, _ = actions.sample_pick_place(x, t, rng)
        xs.append(x)
        trajs.append(traj)
    return np.stack(xs), GripperTrajectory.stack(trajs)


@pytest.mark.parametrize("template", ["small", "shirt"])
def test_results_do_not_depend_on_lanes_or_threads(small_square, template):
    import numba

    from trtm_bench.cloth.templates import get_template

    t = small_square if template == "small" else get_template("shirt")
    n = 7 if template == "small" else 3
    ref = ClothSimulator(t, lanes=1)
    x0, traj = _mixed_programmes(t, ref, n)
    # One cloth at a time, alone: the reference.
    alone = [ref.run(x0[k:k + 1], traj.select([k])) for k in range(n)]
    threads = numba.get_num_threads()
    try:
        for n_threads in (1, threads):
            numba.set_num_threads(n_threads)
            # Fewer lanes than cloths per thread: lanes take the next cloth as theirs end.
            for lanes in (2, 3, 16):
                r = ClothSimulator(t, lanes=lanes).run(x0, traj)
                for k in range(n):
                    assert r.vertices[k].tobytes() == alone[k].vertices[0].tobytes(), (n_threads, lanes, k)
                    assert r.velocities[k].tobytes() == alone[k].velocities[0].tobytes()
                    assert r.frames[k] == alone[k].frames[0] and r.status[k] == alone[k].status[0]
                    assert r.rebuilds[k] == alone[k].rebuilds[0] and r.max_contacts[k] == alone[k].max_contacts[0]
    finally:
        numba.set_num_threads(threads)
    assert len(set(int(a.frames[0]) for a in alone)) > 1  # the cloths end at different frames


def test_lanes_must_be_a_positive_integer(small_square):
    with pytest.raises(ValueError, match="lanes"):
        ClothSimulator(small_square, lanes=0)


@pytest.mark.parametrize("backend", ["kernel", "torch"])
def test_a_cloth_started_inside_the_table_rises_to_it_and_stays(small_square, backend):
    # 5 mm inside: thickness 10 mm puts the surface 5 mm above the table, the cloth starts on the table.
    p = ClothParams(thickness=0.010)
    sim = ClothSimulator(small_square, p, backend=backend)
    floor = p.table_height + 0.5 * p.thickness
    x = sim.rest_state(1, height=floor - 0.005)
    v = np.zeros_like(x)
    empty = GripperTrajectory(np.zeros((1, 0, 0, 3)), np.zeros((1, 0, 0), bool), np.zeros((1, 0, 1), np.int64),
                              settle_frames=4)
    highest = []
    for _ in range(12):  # 48 frames, 4 at a time, each end state checked
        r = sim.run(x, empty, velocities=v)
        assert r.ok.all()
        x, v = r.vertices, r.velocities
        highest.append(float(x[..., 2].max()))
    # Lifted by its penetration, not thrown: never above the surface, at rest on it.
    assert max(highest) <= floor + 1e-6, highest
    assert float(x[..., 2].min()) >= floor - 1e-6
    assert np.abs(v).max() < 1e-3


def test_compression_ratio_lets_a_squeezed_cloth_shorten(small_square):
    # A flat cloth whose columns close in on the left one (0 to 1 m/s across it): symmetric springs
    # of 2e4 N/m hold the edges' lengths; a compliant compression (1e-3 of it) lets them shorten.
    cols = small_square.cols
    shortest = {}
    for ratio in (1.0, 1e-3):
        sim = ClothSimulator(small_square, ClothParams(compression_ratio=ratio))
        x0 = sim.rest_state(1)
        v0 = np.zeros_like(x0)
        v0[0, :, 0] = -np.tile(np.linspace(0.0, 1.0, cols), small_square.rows)
        empty = GripperTrajectory(np.zeros((1, 0, 0, 3)), np.zeros((1, 0, 0), bool), np.zeros((1, 0, 1), np.int64),
                                  settle_frames=2)
        r = sim.run(x0, empty, velocities=v0)
        assert r.ok.all()
        shortest[ratio] = float(edge_strain(r.vertices, small_square).min())
    assert shortest[1.0] > -0.005, shortest
    assert shortest[1e-3] < -0.01, shortest


def test_compression_ratio_one_is_the_symmetric_spring(small_square):
    with pytest.raises(ValueError, match="compression_ratio"):
        ClothParams(compression_ratio=0.0)
    sim = ClothSimulator(small_square)
    assert sim.spring_constants()["compress"] == sim.spring_constants()["stretch"]


@pytest.mark.parametrize("backend", ["kernel", "torch"])
def test_rest_scale_gives_a_smaller_cloth_at_rest(small_square, backend):
    sim = ClothSimulator(small_square, ClothParams(rest_scale=0.96), backend=backend)
    x0 = sim.rest_state(1)
    assert np.allclose(edge_strain(x0, small_square), -0.04)
    empty = GripperTrajectory(np.zeros((1, 0, 0, 3)), np.zeros((1, 0, 0), bool), np.zeros((1, 0, 1), np.int64),
                              settle_frames=48)
    r = sim.run(x0, empty)
    assert r.ok.all()
    # At rest at its own size: it neither moves nor springs back to the template's.
    assert np.abs(r.vertices - x0).max() < 1e-6
    assert np.allclose(edge_strain(r.vertices, small_square), -0.04, atol=1e-5)
    with pytest.raises(ValueError, match="rest_scale"):
        ClothParams(rest_scale=0.2)


@pytest.mark.parametrize("backend", ["kernel", "torch"])
def test_crease_shortens_the_edges_where_the_cloth_folds(small_square, backend):
    # A diagonal half fold of a soft cloth: the grid lines turn sharply at the crease. Without crease the edges keep
    # their length at every turn; with crease 1 the edges at the sharp turns rest at the chord of a
    # strip bent through the turn, and the straight ones keep their length.
    from trtm_bench.gap.calibration import line_strain_and_turn

    ep = fold_episode(small_square, move_s=0.6, settle_s=0.6)
    by = {}
    for crease in (0.0, 1.0):
        params = ClothParams(crease=crease, bend_rigidity_warp=4e-6, bend_rigidity_weft=4e-6)  # the fold stays
        sim = ClothSimulator(small_square, params, backend=backend)
        r = sim.run(ep.initial_vertices[None], ep.trajectory)
        assert r.ok.all() and count_crossings(r.vertices[0], small_square.faces) == 0
        strain, turn = line_strain_and_turn(r.vertices, small_square)
        by[crease] = (float(strain[turn > 90].mean()), float(strain[turn < 10].mean()), int((turn > 90).sum()))
    assert by[0.0][2] > 0 and by[1.0][2] > 0, by
    assert by[0.0][0] > -0.02 and by[1.0][0] < -0.06, by
    assert abs(by[1.0][1]) < 0.01 and abs(by[0.0][1]) < 0.01, by
    with pytest.raises(ValueError, match="crease"):
        ClothParams(crease=2.5)
