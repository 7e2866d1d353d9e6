"""Hardware-in-the-loop harness: nonlinear plant, protocol, targets, runner, metrics."""
