"""Matterport3D formats: ``.house`` files, region ``.ply`` meshes,
their ``fsegs``/``semseg`` side files, camera files, and the mpcat40 /
raw-category mapping onto the mdjax vocabulary.

The dataset needs a licence and is not shipped; these loaders read it where a
user has it. See each module's docstring for its format.
"""

from mdjax.matterport.camera import (
    CameraConf,
    Intrinsics,
    ScanFrame,
    backproject,
    depth_to_metres,
    distort,
    gl_to_cv,
    parse_image_name,
    read_cam,
    read_conf,
    read_intrinsics,
    read_pose,
)
from mdjax.matterport.dataset import (
    Door,
    build_tasks,
    clip_volume,
    door_start,
    face_labels,
    face_objects,
    label_agreement,
    object_id_agreement,
    object_label,
    portal_door,
    read_region_meshes,
    region_objects,
    region_volume,
    sample_surface,
    write_tasks_and_clouds,
)
from mdjax.matterport.house import (
    REGION_LABELS,
    ROOM_BINS,
    SEGMENT_ID_STRIDE,
    Category,
    House,
    Image,
    Level,
    Object,
    Panorama,
    Portal,
    Region,
    Segment,
    Surface,
    Vertex,
    obb_aabb,
    obb_axes,
    obb_corners,
    read_house,
)
from mdjax.matterport.labels import (
    MPCAT40_TO_CLASS,
    CategoryMapping,
    class_name_of,
    embedded_labels,
    label_lookup,
    label_of,
    load_category_mapping,
    map_ids,
)
from mdjax.matterport.ply import RegionMesh, read_ply, write_ply
from mdjax.matterport.segmentation import SegGroup, face_labels_from_semseg, read_fsegs, read_semseg

__all__ = [
    "CameraConf", "Category", "CategoryMapping", "Door", "House", "Image", "Intrinsics", "Level",
    "MPCAT40_TO_CLASS", "Object", "Panorama", "Portal", "REGION_LABELS", "ROOM_BINS", "Region", "RegionMesh",
    "SEGMENT_ID_STRIDE", "ScanFrame", "SegGroup", "Segment", "Surface", "Vertex", "backproject", "build_tasks",
    "class_name_of", "clip_volume", "depth_to_metres", "distort", "door_start", "embedded_labels",
    "face_labels", "face_labels_from_semseg", "face_objects", "gl_to_cv", "label_agreement", "label_lookup",
    "label_of", "load_category_mapping", "map_ids", "obb_aabb", "obb_axes", "obb_corners",
    "object_id_agreement", "object_label", "parse_image_name", "portal_door", "read_cam", "read_conf",
    "read_fsegs", "read_house", "read_intrinsics", "read_ply", "read_pose", "read_region_meshes", "read_semseg",
    "region_objects", "region_volume", "sample_surface", "write_ply", "write_tasks_and_clouds",
]
