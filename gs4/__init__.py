"""GS4: Generalizable Sparse Splatting Semantic SLAM.

Conventions used throughout the package:

- Poses are ``T_world_camera`` (camera-to-world, 4x4, metres) with OpenCV camera
  axes (x right, y down, z forward); ``T_camera_world`` is its inverse.
- Quaternions are ``wxyz``.
- Shape letters: N Gaussians, V views, H/W image size, C classes, F features.
"""

import os as _os

# numba's parallel kernels: OpenMP (shipped with torch). Open3D bundles a TBB too old for
# numba, which would otherwise warn at the first parallel call and fall back anyway.
_os.environ.setdefault("NUMBA_THREADING_LAYER", "omp")

__version__ = "0.1.0"
