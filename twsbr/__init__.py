"""twsbr: LMI-based sliding mode control of a two-wheeled self-balancing robot, from the
robot's parameters to fixed-point C, and the same C in the loop with a nonlinear plant.

Layers, each importing only from those below it (docs/api.md)::

    twsbr.contract, twsbr.qformat, twsbr.errors      the gains.json schema, number formats
    twsbr.plant                                       robot file, model, plant, sensors, the closed loop
    twsbr.codegen (synthesis, verification)           designs and their check at T
    twsbr.codegen (quantise, render, build)           fixed-point C and the images
    twsbr.hil                                         targets, links, runs, scores, reports
    twsbr.api, twsbr.cli                              the stages as functions; the command line
"""

import os

__version__ = "0.1.0"

# Our matrices are at most 6x6: BLAS worker threads gain nothing, and after a call they
# busy-wait for more work, which halves the speed of a HIL run that follows on a 2-core
# machine (docs/hil.md).  Takes effect when this package is imported before numpy.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
del _var
