"""twsbr code generator: robot model, controller synthesis, fixed-point C rendering."""

import os

__version__ = "0.1.0"

# Our matrices are at most 6x6: BLAS worker threads gain nothing, and after a call they
# busy-wait for more work, which halves the speed of a HIL run that follows on a 2-core
# machine (docs/hil.md).  Takes effect when this package is imported before numpy.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
del _var
