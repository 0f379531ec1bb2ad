"""Which preconditioner each implicit system's CG takes at a step (method.md section 7.5, eq. (38)).

``numerics.preconditioner`` names one preconditioner for both systems, or ``auto``:

- the PPE is deflated (Jacobi with the coarse space) while SSOR would need more than
  PPE_THRESHOLD iterations, estimated from the last solve (a deflated solve counts 2x its
  iterations); SSOR otherwise. A closed domain's PPE (no Dirichlet row) is singular in the
  constants, and so would its coarse matrix be: SSOR.
- the viscous system is SSOR-deflated while SSOR would need more than VISC_THRESHOLD iterations in
  two steps running (the smaller of the last two counts; a deflated step counts 4x its own, so
  that a deflated step's ~20 iterations do not flip it back: hysteresis). The first step's count
  (from rest, a zero guess) is no measure of the flow's and is not taken. A deflated solve that
  stalls (short of the tolerance by more than STALL_FACTOR) is redone with SSOR, and SSOR is then
  kept for BLOCK_STEPS steps. A deflated PPE solve that breaks down (a NaN residual, or one more
  than 100x its tolerance, which would stop the run) is redone with SSOR from p^n at that step.

The policy's whole state is :meth:`state` / :meth:`restore`: the checkpoint saves and restores it,
so a resumed run chooses as the uninterrupted one.
"""

PPE_THRESHOLD = 20
VISC_THRESHOLD = 40
BLOCK_STEPS = 200
STALL_FACTOR = 10.0


class PreconditionerPolicy:
    def __init__(self, name: str):
        self.name = name  # auto, or one preconditioner for both systems
        self.ppe_estimate = 0     # the PPE's expected SSOR iterations
        self.visc_estimate = 0    # the viscous system's: the smaller of the last two steps' counts
        self.visc_count = 0       # ... the last step's
        self.blocked_until = 0    # step before which auto keeps the viscous system on SSOR
        self.fallbacks = 0        # deflated viscous solves that stalled and were redone with SSOR
        self.ppe_fallbacks = 0    # deflated PPE solves that broke down and were redone with SSOR

    # ------------------------------------------------------------------ choices
    def for_ppe(self, closed: bool) -> str:
        pre = self.name
        if pre == "auto":
            pre = "deflated" if self.ppe_estimate > PPE_THRESHOLD else "ssor"
        if closed and pre in ("deflated", "ssor_deflated"):
            pre = "ssor"
        return pre

    def for_viscous(self, step: int) -> str:
        if self.name != "auto":
            return self.name
        deflate = self.visc_estimate > VISC_THRESHOLD and step >= self.blocked_until
        return "ssor_deflated" if deflate else "ssor"

    # ------------------------------------------------------------------ what the solves report
    def ppe_solved(self, iterations: int, deflated: bool):
        self.ppe_estimate = 2 * iterations if deflated else iterations

    def viscous_solved(self, step: int, iterations: int, deflated: bool):
        count = (4 * iterations if deflated else iterations) if step else 0
        self.visc_estimate = min(count, self.visc_count)
        self.visc_count = count

    def stalled(self, residual: float, tol: float) -> bool:
        """Whether a deflated viscous solve stalled (it is then redone with SSOR)."""
        return not residual <= STALL_FACTOR * tol

    def ppe_fell_back(self):
        self.ppe_fallbacks += 1

    def fell_back(self, step: int):
        self.fallbacks += 1
        self.blocked_until = step + BLOCK_STEPS

    # ------------------------------------------------------------------ state
    def state(self) -> dict:
        return {"ppe_estimate": self.ppe_estimate, "visc_estimate": self.visc_estimate,
                "visc_count": self.visc_count, "blocked_until": self.blocked_until, "fallbacks": self.fallbacks,
                "ppe_fallbacks": self.ppe_fallbacks}

    def restore(self, s: dict):
        for k, v in s.items():
            if k not in self.state():
                raise KeyError(k)
            setattr(self, k, int(v))
