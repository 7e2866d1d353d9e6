"""twsbr code generator: robot model, controller synthesis, fixed-point C rendering."""

__version__ = "0.1.0"
