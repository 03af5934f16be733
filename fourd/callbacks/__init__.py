"""Lightning callbacks of the systems, configured beside each model (``callbacks.<name>``, conf/model/*.yaml) or in an
experiment: validation pictures and mesh metrics for TensorBoard, and the SDF's staged bypass schedule. The systems
themselves only train."""

from fourd.callbacks.bypass import BypassSchedule
from fourd.callbacks.meshes import SDFMeshes
from fourd.callbacks.pictures import DeformationPictures, DiffusionSamples

__all__ = ["BypassSchedule", "SDFMeshes", "DeformationPictures", "DiffusionSamples"]
