"""Exporters (per-frame OBJ/PLY, animated GLB, rigged GLB, .anime, npz), user mesh / point-cloud loading, headless previews."""

from fourd.io.export import RiggedMotion, export_sequence, load_mesh, load_point_cloud, write_frame
from fourd.io.gltf import read_animated_glb, vertex_normals, write_animated_glb
from fourd.io.skinned import RigReport, read_skinned_glb, write_rigged_glb
from fourd.io.preview import (
    Camera,
    color_by_part,
    comparison_image,
    part_palette,
    render_frames,
    render_points,
    save_comparison,
    save_gif,
    save_point_strip,
    save_strip,
)

__all__ = [
    "RiggedMotion",
    "RigReport",
    "export_sequence",
    "write_rigged_glb",
    "read_skinned_glb",
    "write_frame",
    "load_mesh",
    "load_point_cloud",
    "write_animated_glb",
    "read_animated_glb",
    "vertex_normals",
    "Camera",
    "render_frames",
    "render_points",
    "save_strip",
    "save_point_strip",
    "save_comparison",
    "comparison_image",
    "save_gif",
    "color_by_part",
    "part_palette",
]
