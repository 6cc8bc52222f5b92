"""gainfield: closed-loop Drake simulation of autonomous implicit reconstruction."""

import os as _os

# torch's CPU BLAS is Intel MKL, whose results can change from run to run with the
# memory alignment of the operands; conditional numerical reproducibility in strict mode
# makes a CPU mission repeat exactly for one seed.  Set before torch loads MKL.
_os.environ.setdefault("MKL_CBWR", "AUTO,STRICT")

# numba's parallel loops (grid_march, tsdf_kernel, metrics) on OpenMP before TBB: an older
# TBB on the path (as some wheels bring) is refused with a warning on every first use;
# OpenMP is there wherever torch is.  The variable is read when numba loads; if it already
# has, its config is set directly.
if "NUMBA_THREADING_LAYER_PRIORITY" not in _os.environ:   # a user's choice stands
    _os.environ["NUMBA_THREADING_LAYER_PRIORITY"] = "omp tbb workqueue"
    if "numba" in __import__("sys").modules:
        __import__("sys").modules["numba"].config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]

__version__ = "0.1.0"
