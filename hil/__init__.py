"""Hardware-in-the-loop harness: nonlinear plant, protocol, targets, runner, metrics."""

import codegen  # noqa: F401  (first: it limits the BLAS threads before numpy is loaded)
