"""Fixed-step one-step integration schemes of the model, for symbolic (CasADi) or NumPy states.

Shared by the NLP transcription (``odin_id.planning.nlp``, Heun as in the paper or RK4 per interval), the
tracker's clock estimate (``odin_id.video.clock``: RK4 chains through the logged commands) and the
output-error fit (``odin_id.identification``: one RK4 step per logged command). The adaptive
integrators (DOP853, cvodes) are in ``odin_id.simulation``.
"""

from __future__ import annotations

__all__ = ["SCHEMES", "heun_step", "rk4_step"]


def heun_step(f, x, u, p, h):
    """Heun's scheme (explicit trapezoidal rule), the paper's discretisation; u held over the step."""
    k1 = f(x, u, p)
    k2 = f(x + h * k1, u, p)
    return x + h / 2 * (k1 + k2)


def rk4_step(f, x, u, p, h):
    """Classical fourth-order Runge-Kutta, u held over the step."""
    k1 = f(x, u, p)
    k2 = f(x + h / 2 * k1, u, p)
    k3 = f(x + h / 2 * k2, u, p)
    k4 = f(x + h * k3, u, p)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


SCHEMES = {"heun": heun_step, "rk4": rk4_step}
"""Integration scheme of one step: name -> step(f, x, u, p, h) with f(x, u, p) -> xdot."""
