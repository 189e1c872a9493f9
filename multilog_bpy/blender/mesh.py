"""Blender mesh objects from the core's Mesh (mm -> m here) and their poses."""

from __future__ import annotations

import bpy
import numpy as np

from ..mesh import Mesh
from .units import MM_PER_M, matrix_from_T_mm


def mesh_data_from_mesh(name: str, mesh: Mesh) -> bpy.types.Mesh:
    """A new ``bpy.types.Mesh`` with ``mesh``'s triangles, vertices converted to metres (vertex colours as a
    'Col' byte-colour attribute when present)."""
    data = bpy.data.meshes.new(name)
    v = (mesh.vertices_mm / MM_PER_M).astype(np.float32)
    f = mesh.faces.astype(np.int32)
    data.vertices.add(len(v))
    data.vertices.foreach_set("co", v.ravel())
    data.loops.add(f.size)
    data.loops.foreach_set("vertex_index", f.ravel())
    data.polygons.add(len(f))
    data.polygons.foreach_set("loop_start", np.arange(0, f.size, 3, dtype=np.int32))
    data.polygons.foreach_set("loop_total", np.full(len(f), 3, dtype=np.int32))
    if mesh.colors is not None:
        attr = data.color_attributes.new("Col", "BYTE_COLOR", "POINT")
        rgba = np.concatenate([mesh.colors / 255.0, np.ones((len(v), 1))], 1).astype(np.float32)
        attr.data.foreach_set("color", rgba.ravel())
    data.update()
    data.validate()
    return data


def create_mesh_object(name: str, mesh: Mesh, collection=None, pass_index: int = 0) -> bpy.types.Object:
    """Create an object named ``name`` from ``mesh`` (mm) with ``pass_index`` (the Object Index pass id)."""
    obj = bpy.data.objects.new(name, mesh_data_from_mesh(name, mesh))
    (collection or bpy.context.scene.collection).objects.link(obj)
    obj.pass_index = int(pass_index)
    return obj


def set_object_pose(obj: bpy.types.Object, T_world_obj_mm) -> None:
    """Place ``obj`` (model frame) at ``T_world_obj_mm`` (4x4, mm)."""
    obj.matrix_world = matrix_from_T_mm(T_world_obj_mm)
