"""The pure data path shared by both nodes and the simulator: no I/O sockets, no clocks.

Sub-modules
-----------
skeleton   joint tree, motion, forward and inverse kinematics, resampling
rotations  vectorised Euler / matrix / quaternion helpers
formats    ASF/AMC and BVH readers, the BVH writer
errors     the package's exception tree
"""
