"""gainfield: closed-loop Drake simulation of autonomous implicit reconstruction."""

import os as _os

# torch's CPU BLAS is Intel MKL, whose results can change from run to run with the
# memory alignment of the operands; conditional numerical reproducibility in strict mode
# makes a CPU mission repeat exactly for one seed.  Set before torch loads MKL.
_os.environ.setdefault("MKL_CBWR", "AUTO,STRICT")

__version__ = "0.1.0"
