"""The compiled interval kernel and its numpy reference.

For one measurement interval, from the belief ``(x̄, Σ, Λ)`` at its start and the nominal
control ``ǔ``, the kernel returns at every grid point ``τ_j = j Δt / m`` (``j = 0..m``, the
first with the belief after the previous update, the last with the belief before the next)
the barrier value ``h`` and the barrier condition ``ḣ + λh`` of every constraint, and the
belief after the Kalman update at the interval's end.

The constraints and their order are those of :class:`symgbt.constraints.Constraints`:
obstacle boxes through the separating half-space at the Euclidean closest point of the box
to the mean position (recomputed at every grid point; the face of largest margin when the
mean is inside), general polytope obstacles through their face of largest margin, state
half-spaces used directly, control faces.

The kernel is CasADi SX in compact form: one per-grid-point function, mapped over the grid
(the generated C is a loop over the grid calling it), and the end-of-interval jump, in one
function. Flow tables, gain, system matrices and constraint data are inputs, so ``Δt``,
``K``, noise levels, obstacle positions and risks change without a recompile; only the
structure is compiled in: dimensions, sparsity patterns, the number of constraints of each
kind, the outputs, and the grid size ``m + 1``. (The grid size could be left to a run-time
``Function.map`` over the compiled point kernel, but that costs about 0.3 µs per grid point
in call overhead, doubling the interval time; a new ``m`` costs one compile instead.)
The function is generated as C, compiled with the machine's C compiler (``$CC``, else
``gcc``; flags ``$SYMGBT_CFLAGS``, default ``-O2``), cached on disk (``$SYMGBT_CACHE_DIR``
or the user cache directory, never the working directory) and called through
``Function.buffer()`` on preallocated arrays. Without a compiler the same function runs on
CasADi's virtual machines through the same buffer API, with one warning.

:meth:`IntervalKernel.lanes` evaluates the same algorithm for many runs of intervals in one
call (:class:`KernelLanes`): :mod:`symgbt.kernels.lanes` writes it as C over GCC's vectors of
:data:`LANES` doubles, compiled for the machine's own vector instructions, each lane rounding
as the scalar kernel does, and steps each run from one interval to the next in compiled code.

Beside the kernels, :mod:`symgbt.kernels.rollout` holds the Monte Carlo's compiled rollout
loop (C written for it, not generated), which the LTI closed loop runs its fine steps in.
"""

from ._compile import bind_buffers, cache_dir, compiled_function, signature
from .interval import IntervalKernel, IntervalOutput, KernelLanes, LinearisedKernel
from .lanes import LANES
from .reference import CertificationFlow, CertifiedOutput, certified_reference, interval_reference

__all__ = [
    "IntervalKernel",
    "IntervalOutput",
    "KernelLanes",
    "LANES",
    "LinearisedKernel",
    "compiled_function",
    "bind_buffers",
    "interval_reference",
    "cache_dir",
    "signature",
    "CertificationFlow",
    "CertifiedOutput",
    "certified_reference",
]
