"""Synthesis and code generation: designs and their check at T (synth, verify, pipeline,
gains, audit), then the fixed-point design, the rendered C and the images (quantise,
estimator, render, build)."""
