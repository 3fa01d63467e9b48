
"""trtm_bench Blender peer: python trtm_blender_peer.py in.npz out.npz (needs bpy and numpy)."""
import json
import sys
import time

import bpy
import numpy as np


def evaluated_vertices(obj):
    """World positions [V, 3] of the evaluated mesh (modifier stack incl. cloth)."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    ob_eval = obj.evaluated_get(depsgraph)
    mesh = ob_eval.to_mesh()
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
    mesh.vertices.foreach_get("co", co)
    ob_eval.to_mesh_clear()
    co = co.reshape(-1, 3)
    mat = np.array(obj.matrix_world, dtype=np.float64)
    return co @ mat[:3, :3].T + mat[:3, 3]


def main(inp, out):
    d = np.load(inp)
    s = json.loads(str(d["settings"]))
    rest, faces, initial = d["rest"], d["faces"], d["initial"]
    path, active, grasped = d["path"], d["active"], int(d["grasped"])
    n_frames = len(path)
    t0 = time.perf_counter()

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = int(s["fps"])
    scene.render.fps_base = float(s["fps_base"])
    # Frame 1 is the initial state; simulating frame t of the programme yields frame t + 2.
    scene.frame_start = 1
    scene.frame_end = n_frames + 1
    scene.use_gravity = True
    scene.gravity = (0.0, 0.0, -float(s["gravity"]))

    mesh = bpy.data.meshes.new("cloth")
    mesh.from_pydata([tuple(map(float, v)) for v in initial], [],
                     [tuple(int(i) for i in f) for f in faces])
    mesh.update()
    cloth = bpy.data.objects.new("cloth", mesh)
    scene.collection.objects.link(cloth)
    rest_key = None
    if s["use_rest_key"]:
        cloth.shape_key_add(name="Basis", from_mix=False)
        rest_key = cloth.shape_key_add(name="rest", from_mix=False)
        for i, v in enumerate(rest):
            rest_key.data[i].co = tuple(map(float, v))
        rest_key.value = 0.0

    pin = cloth.vertex_groups.new(name="pin")
    pin.add([grasped], 1.0, "REPLACE")

    prefs = bpy.context.preferences.edit
    # The gripper follows the path linearly between frames, like the other peers' substeps.
    prefs.keyframe_new_interpolation_type = "LINEAR"
    gripper = bpy.data.objects.new("gripper", None)
    scene.collection.objects.link(gripper)
    gripper.location = tuple(map(float, path[0]))
    gripper.keyframe_insert("location", frame=1)
    for t, p in enumerate(path):
        gripper.location = tuple(map(float, p))
        gripper.keyframe_insert("location", frame=t + 2)
    scene.frame_set(1)
    bpy.context.view_layer.update()

    hook = cloth.modifiers.new("gripper_hook", "HOOK")
    hook.object = gripper
    hook.vertex_indices_set([grasped])
    hook.falloff_type = "NONE"
    hook.strength = 1.0
    hook.center = gripper.location
    # Bind at frame 1: the hook then moves the vertex by the gripper's displacement.
    hook.matrix_inverse = gripper.matrix_world.inverted()

    # Releasing = pin weight 0: the cloth re-reads its pin group every frame, so a weight modifier
    # above it with an animated influence switches the pin off at the release frame.
    release = cloth.modifiers.new("release", "VERTEX_WEIGHT_MIX")
    release.vertex_group_a = "pin"
    release.default_weight_b = 0.0
    release.mix_mode = "SET"
    release.mix_set = "A"
    prefs.keyframe_new_interpolation_type = "CONSTANT"
    release.mask_constant = 0.0
    release.keyframe_insert("mask_constant", frame=1)
    hold = int(s["hold_frames"])
    release.mask_constant = 1.0
    release.keyframe_insert("mask_constant", frame=hold + 2)

    mod = cloth.modifiers.new("cloth", "CLOTH")
    cs = mod.settings
    cs.quality = int(s["quality"])
    cs.time_scale = float(s["time_scale"])
    cs.mass = float(s["vertex_mass"])
    cs.air_damping = float(s["air_damping"])
    cs.bending_model = "ANGULAR"
    cs.tension_stiffness = cs.compression_stiffness = float(s["tension"])
    cs.shear_stiffness = float(s["shear"])
    cs.bending_stiffness = float(s["bending"])
    cs.tension_damping = cs.compression_damping = float(s["tension_damping"])
    cs.shear_damping = float(s["shear_damping"])
    cs.bending_damping = float(s["bending_damping"])
    cs.vertex_group_mass = "pin"
    cs.use_dynamic_mesh = False
    if rest_key is not None:
        cs.rest_shape_key = rest_key
    cs.effector_weights.gravity = 1.0
    cc = mod.collision_settings
    cc.use_collision = True
    cc.distance_min = float(s["distance_min"])
    cc.use_self_collision = bool(s["self_collision"])
    cc.self_distance_min = float(s["self_distance"])
    cc.self_friction = float(s["self_friction"])
    mod.point_cache.frame_start = 1
    mod.point_cache.frame_end = n_frames + 1

    half, z = float(s["table_half"]), float(s["table_height"])
    table_mesh = bpy.data.meshes.new("table")
    table_mesh.from_pydata([(-half, -half, z), (half, -half, z), (half, half, z), (-half, half, z)],
                           [], [(0, 1, 2, 3)])
    table_mesh.update()
    table = bpy.data.objects.new("table", table_mesh)
    scene.collection.objects.link(table)
    table.modifiers.new("collision", "COLLISION")
    table.collision.thickness_outer = float(s["table_thickness_outer"])
    table.collision.cloth_friction = float(s["table_friction"])

    scene.frame_set(1)
    start = evaluated_vertices(cloth)
    setup_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    # Stepping frame by frame fills the cloth's point cache in order (an in-memory bake).
    for frame in range(2, n_frames + 2):
        scene.frame_set(frame)
    wall_s = time.perf_counter() - t1
    final = evaluated_vertices(cloth)
    np.savez(out, final=final, initial=start, wall_s=wall_s, setup_s=setup_s, frames=n_frames)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
