"""scc-taichi: 2D incompressible SPH of fresh self-compacting concrete in the slump-flow and L-box tests."""
__version__ = "0.1.0"
