"""Matterport3D formats (issue 4 §6): ``.house`` files, region ``.ply`` meshes,
camera files, and the mpcat40 / raw-category mapping onto the mdjax vocabulary.

The dataset needs a licence and is not shipped; these loaders read it where a
user has it. See each module's docstring for its format.
"""

from mdjax.matterport.camera import (CameraConf, Intrinsics, ScanFrame, backproject, depth_to_metres, distort,
                                     gl_to_cv, parse_image_name, read_conf, read_intrinsics, read_pose)
from mdjax.matterport.dataset import (Door, build_tasks, door_start, face_labels, object_label, portal_door,
                                      region_objects, region_volume, sample_surface)
from mdjax.matterport.house import (REGION_LABELS, ROOM_BINS, Category, House, Image, Level, Object, Panorama,
                                    Portal, Region, Segment, Surface, Vertex, obb_aabb, obb_axes, obb_corners,
                                    read_house)
from mdjax.matterport.labels import (MPCAT40_TO_CLASS, CategoryMapping, class_name_of, embedded_labels, label_lookup,
                                     label_of, load_category_mapping, map_ids)
from mdjax.matterport.ply import RegionMesh, read_ply, write_ply

__all__ = [
    "CameraConf", "Category", "CategoryMapping", "Door", "House", "Image", "Intrinsics", "Level", "MPCAT40_TO_CLASS",
    "Object", "Panorama", "Portal", "REGION_LABELS", "ROOM_BINS", "Region", "RegionMesh", "ScanFrame", "Segment",
    "Surface", "Vertex", "backproject", "build_tasks", "class_name_of", "depth_to_metres", "distort",
    "door_start", "embedded_labels", "face_labels", "gl_to_cv", "label_lookup", "label_of",
    "load_category_mapping", "map_ids", "obb_aabb", "obb_axes", "obb_corners", "object_label", "parse_image_name",
    "portal_door", "read_conf", "read_house", "read_intrinsics", "read_ply", "read_pose", "region_objects",
    "region_volume", "sample_surface", "write_ply",
]
