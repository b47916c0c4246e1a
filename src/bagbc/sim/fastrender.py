"""Lighter visual geometry for CPU point-cloud rendering.

On a CPU, SAPIEN renders through Mesa's lavapipe and the frame time is set by triangle count,
not pixels: the Panda's visual meshes hold ~135k triangles and the ground plane 20k, while the
objects a policy cares about hold a few hundred. Decimating every mesh above ``min_triangles`` to
10% and removing the ground's visual makes a frame about 4x cheaper, while the robot's points move
by about 2 mm and its colours by a few 1/255 (``python benchmarks/bench_eval.py`` measures both).

Conversion and evaluation both call :func:`lighten_scene` through :func:`bagbc.envs.make.make_env`
with the render mode recorded in the dataset manifest, so the policy is trained and evaluated on
identically rendered clouds.
"""

from __future__ import annotations

import numpy as np

_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _weld(vertices: np.ndarray, triangles: np.ndarray, tol: float = 1e-5):
    """Merge vertices that coincide (glTF meshes split them per face for normals and uvs);
    quadric decimation needs shared vertices to collapse edges sensibly."""
    key = np.round(vertices / tol).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return vertices[first], inverse.reshape(-1)[triangles]


def _vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    face_n = np.cross(
        vertices[triangles[:, 1]] - vertices[triangles[:, 0]],
        vertices[triangles[:, 2]] - vertices[triangles[:, 0]],
    )
    normals = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normals, triangles[:, k], face_n)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True) + 1e-12
    return normals.astype(np.float32)


def decimate(vertices: np.ndarray, triangles: np.ndarray, keep: float, key=None):
    """Return (vertices, triangles, normals) of the mesh reduced to about ``keep`` of its triangles."""
    if key is not None and key in _CACHE:
        return _CACHE[key]
    import fast_simplification

    v, f = _weld(vertices.astype(np.float32), triangles.astype(np.int64))
    v2, f2 = fast_simplification.simplify(v, f.astype(np.int32), target_reduction=1.0 - keep)
    v2 = np.ascontiguousarray(v2, dtype=np.float32)
    f2 = np.ascontiguousarray(f2, dtype=np.uint32)
    out = (v2, f2, _vertex_normals(v2, f2.astype(np.int64)))
    if key is not None:
        _CACHE[key] = out
    return out


def lighten_scene(env, keep: float = 0.1, min_triangles: int = 2000, drop_names=("ground",)) -> dict:
    """Decimate heavy visual meshes and remove the visuals of ``drop_names`` in every sub-scene.

    Returns counts of triangles before and after, for logging. Safe to call twice: entities
    already processed carry a marker and are skipped.
    """
    import sapien

    before = after = 0
    for sub_scene in env.unwrapped.scene.sub_scenes:
        for entity in sub_scene.entities:
            body = entity.find_component_by_type(sapien.render.RenderBodyComponent)
            if body is None or getattr(body, "name", "") == "bagbc-light":
                continue
            if any(entity.name == n or entity.name.endswith("_" + n) for n in drop_names):
                entity.remove_component(body)
                continue
            meshes = [s for s in body.render_shapes if isinstance(s, sapien.render.RenderShapeTriangleMesh)]
            tris = sum(p.triangles.shape[0] for s in meshes for p in s.parts)
            before += tris
            if tris < min_triangles or len(meshes) != len(body.render_shapes):
                after += tris
                continue
            light = sapien.render.RenderBodyComponent()
            light.name = "bagbc-light"
            for shape in meshes:
                for i, part in enumerate(shape.parts):
                    n = part.triangles.shape[0]
                    if n * keep < 50:
                        v, f = part.vertices.astype(np.float32), part.triangles.astype(np.uint32)
                        nrm = _vertex_normals(v, f.astype(np.int64))
                    else:
                        key = (shape.filename, i, part.vertices.shape[0], n, keep)
                        v, f, nrm = decimate(part.vertices, part.triangles, keep, key=key)
                    after += f.shape[0]
                    material = sapien.render.RenderMaterial(base_color=part.material.base_color)
                    new = sapien.render.RenderShapeTriangleMesh(
                        v, f, nrm, np.zeros((v.shape[0], 2), np.float32), material
                    )
                    new.local_pose = shape.local_pose
                    new.scale = shape.scale
                    light.attach(new)
            entity.remove_component(body)
            entity.add_component(light)
    return {"triangles_before": before, "triangles_after": after}


def unlit_shader():
    """ManiSkill3's camera shader config for SAPIEN's one-pass 'trivial' shader pack: base colours
    (8-bit; SAPIEN hands them over as 8-bit or as floats, by what its renderer compiled before in
    the process, and floats are rounded as the 8-bit target rounds),
    float camera-frame positions (handed on in millimetres, as ManiSkill3's point-cloud code
    expects) and the same per-link segmentation as its default packs. Its single pass has no
    lights, shadows or composite stage, so lavapipe compiles almost nothing before the first
    frame (``python benchmarks/bench_eval.py shading`` measures both)."""
    import torch
    from mani_skill.render.shaders import ShaderConfig

    return ShaderConfig(
        shader_pack="trivial",
        texture_names={"Color": ["rgb"], "Position": ["position", "depth"], "Segmentation": ["segmentation"]},
        texture_transforms={
            "Color": lambda d: {"rgb": d[..., :3] if d.dtype == torch.uint8 else
                                (d[..., :3].clamp(0, 1) * 255).round().to(torch.uint8)},
            "Position": lambda d: {"position": d[..., :3] * 1000.0, "depth": -d[..., [2]] * 1000.0},
            "Segmentation": lambda d: {"segmentation": d[..., [1]].to(torch.int16)},
        },
    )

