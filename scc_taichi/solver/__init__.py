from .isph import ISPH, StepInfo, SolverError  # noqa: F401
