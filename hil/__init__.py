"""Hardware in the loop: the firmware on a target (host build, simavr, a board) behind a
link, as the controller of the one closed loop; scores, reports, batches of runs."""
