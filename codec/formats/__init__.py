"""Motion file formats: Acclaim ASF/AMC and BVH readers, a BVH writer."""

from .asf import read_amc, read_asf
from .bvh import read_bvh, write_bvh

__all__ = ["read_amc", "read_asf", "read_bvh", "write_bvh"]
