"""Hybrid belief dynamics: the ODEs of Theorem 1 between measurements, Kalman jumps at them.

Between measurements (``τ ∈ [0, Δt]`` after ``t_k``) the expected belief flows by

    x̄' = A x̄ + B ǔ,   Σ' = A Σ + Σ Aᵀ + G Q Gᵀ,   Λ' = A_cl Λ + Λ A_clᵀ,  A_cl = A − B K,

whose exact solution for LTI systems is tabulated on the sub-step grid (:class:`FlowTables`).
At a measurement ``S = C Σ⁻ Cᵀ + R``, ``L = Σ⁻ Cᵀ S⁻¹``, ``Σ⁺ = (I − LC) Σ⁻ (I − LC)ᵀ + L R Lᵀ``
and ``Λ⁺ = Λ⁻ + L S Lᵀ``, so ``Γ = Σ + Λ`` is continuous across the jump. Where a sensing
schedule (:mod:`symgbt.sensing`) has no measurement, there is no jump.

The right-hand side and the jump are also built symbolically in CasADi
(:func:`belief_rhs`, :func:`kalman_jump`): those expressions are what the barrier
derivatives differentiate along and what the compiled interval kernel is made of.

:class:`DiscreteBeliefDynamics` is the discrete-time baseline (the paper's eqs.
discreteKF1–4), which knows the belief at measurement times only.
"""

from ._common import SYSTEM_NOISE, FlowTables, belief_rhs, kalman_jump, kalman_update, rk4
from .lti import BeliefDynamics, DiscreteBeliefDynamics
from .nonlinear import (
    INTERNAL_STEPS,
    DiscreteNonlinearDynamics,
    NonlinearBeliefDynamics,
    belief_rates,
    discrete_function,
    discrete_step,
    linearised_step,
    nominal_sensitivities,
)

__all__ = [
    "BeliefDynamics",
    "DiscreteBeliefDynamics",
    "FlowTables",
    "NonlinearBeliefDynamics",
    "DiscreteNonlinearDynamics",
    "discrete_step",
    "discrete_function",
    "linearised_step",
    "nominal_sensitivities",
    "belief_rates",
    "belief_rhs",
    "kalman_jump",
    "kalman_update",
    "rk4",
    "SYSTEM_NOISE",
    "INTERNAL_STEPS",
]
