"""navpose-generator-voxel: Chen et al. (ECCV 2020) voxel generator plugin for navpose (entry point ``voxel``).

Modules: ``config`` (VoxelConfig), ``networks`` (the original architecture), ``mapping`` (core state ->
original inputs), ``priors``, ``checkpoint`` (navpose / original layouts), ``generator`` (VoxelGenerator),
``data`` (two-view pairs), ``train`` (Lightning training, ``navpose-voxel-train``).
"""

__version__ = "0.1.0"
