"""A gymnasium environment over a problem's true system, for policies tested that way
(``pip install "symgbt[gym]"``).

:class:`ExecutionEnv` is :func:`symgbt.execute`'s world one measurement interval per step:
the true system (the model's plant, :meth:`BeliefModel.plant`) driven by the control the
action gives, held over the fine steps of the interval, measured at its end (where its true
position has a sensor), with the robot's filter of a plan's :class:`symgbt.Executor`
updated by the measurement. With ``action="residual"`` the action is added to the plan's own
feedback at every fine step (a policy learnt on top of the plan); with ``action="control"``
it is the control itself. Observations are the filter's belief and the measurement; a step
costs ``Δt``; reaching the goal ends the episode with ``+goal_reward``, a collision or a
control outside ``U`` with ``−violation_penalty``; the plan's end truncates it.
"""

from __future__ import annotations

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
except ImportError as exc:          # pragma: no cover - the optional dependency
    raise ImportError("symgbt.gym needs gymnasium: pip install \"symgbt[gym]\"") from exc

from . import models
from ._linalg import sqrt_psd
from ._validation import as_choice, as_positive
from .execution import Executor

__all__ = ["ExecutionEnv"]


class ExecutionEnv(gymnasium.Env):
    """A plan's world as a gymnasium environment (see :mod:`symgbt.gym`).

    Parameters
    ----------
    problem : Problem
        The problem (the system, its sensor, obstacles, goal, start belief).
    plan : Plan
        The plan whose filter and feedback the robot runs.
    action : {"residual", "control"}
        The action added to the plan's feedback, or the control itself.
    fine_steps : int, optional
        Fine steps per measurement interval (``4 m``).
    goal_reward, violation_penalty : float
        The reward of reaching the goal, the penalty of a violation.

    Attributes
    ----------
    observation_space : gymnasium.spaces.Dict
        ``estimate`` (n), ``covariance`` (n²), ``measurement`` (p; zeros when none),
        ``measured`` (0 or 1), ``time`` (s).
    action_space : gymnasium.spaces.Box
        Controls (``U``'s bounding box) or residuals of the same span.
    """

    metadata = {"render_modes": []}

    def __init__(self, problem, plan, action="residual", fine_steps=None, goal_reward=10.0,
                 violation_penalty=10.0):
        self.problem, self.plan = problem, plan
        self.mode = as_choice("action", action, ("residual", "control"))
        self.fine = plan.fine_steps(fine_steps)
        self.goal_reward = as_positive("goal_reward", goal_reward)
        self.violation_penalty = as_positive("violation_penalty", violation_penalty)
        s = problem.system
        self.system, self.h = s, s.dt / self.fine
        self._plant = models.model_class(plan.mode, s).plant(s, self.h)
        lo, hi = problem.control_bounds.bounding_box()
        span = hi - lo
        if self.mode == "residual":
            lo, hi = -span, span
        self.action_space = spaces.Box(lo.astype(np.float64), hi.astype(np.float64),
                                       dtype=np.float64)
        n, p = s.n_states, s.n_outputs
        inf = np.inf
        self.observation_space = spaces.Dict({
            "estimate": spaces.Box(-inf, inf, (n,), np.float64),
            "covariance": spaces.Box(-inf, inf, (n * n,), np.float64),
            "measurement": spaces.Box(-inf, inf, (p,), np.float64),
            "measured": spaces.Discrete(2),
            "time": spaces.Box(0.0, inf, (1,), np.float64),
        })
        self._ex = None

    def reset(self, seed=None, options=None):
        """Draw the true start and the robot's estimate (as :func:`symgbt.execute` does).

        Parameters
        ----------
        seed : int, optional
            Seeds the environment's stream (gymnasium's convention).
        options : dict, optional
            Unused.

        Returns
        -------
        observation : dict
        info : dict
        """
        super().reset(seed=seed)
        rng, b0, n = self.np_random, self.problem.start, self.system.n_states
        xh = b0.mean + sqrt_psd(b0.Lambda) @ rng.standard_normal(n)
        self._x = xh + sqrt_psd(b0.Sigma) @ rng.standard_normal(n)
        self._ex = Executor(self.problem, self.plan,
                            estimate=type(b0)(xh, b0.Sigma), fine_steps=self.fine)
        self._i = 0
        return self._observation(None), {"state": self._x.copy()}

    def step(self, action):
        """One measurement interval under the action.

        Parameters
        ----------
        action : array_like, shape (m,)
            A residual on the plan's feedback, or the control.

        Returns
        -------
        observation : dict
        reward : float
        terminated, truncated : bool
        info : dict
            ``state`` (the true state), ``violated``, ``reached_goal``.
        """
        a = np.asarray(action, dtype=float).reshape(self.action_space.shape)
        ex, cons, pos = self._ex, self.problem.constraints, list(self.system.position)
        violated = False
        for _ in range(self.fine):
            t = self._i * self.h
            u = ex.control(t) + a if self.mode == "residual" else a
            ex.apply(t, u)                       # the filter predicts with what is applied
            violated |= bool(cons.control_violations(u[None])[0])
            self._x = self._plant.step(self._x, u, self.h, self.np_random)
            self._i += 1
            violated |= bool(any(v[0] for v in cons.state_violations(self._x[None]).values()))
        t = self._i * self.h
        sensing, R = self.problem.sensing, self.system.R
        if sensing is not None:
            R = sensing.noise(int(sensing.sensor(self._x[pos])))
        z = None if R is None else self._plant.observe(self._x, R, self.np_random)
        ex.measure(t, z, R)
        reached = bool(self.problem.task.satisfied(self._x[pos][None, None], self.h)[0])
        reward = -self.system.dt
        if violated:
            reward -= self.violation_penalty
        elif reached:
            reward += self.goal_reward
        terminated = violated or reached
        truncated = not terminated and ex.done
        return self._observation(z), reward, terminated, truncated, {
            "state": self._x.copy(), "violated": violated, "reached_goal": reached}

    def _observation(self, z):
        ex, p = self._ex, self.system.n_outputs
        return {"estimate": ex.mean, "covariance": ex.covariance.ravel(),
                "measurement": np.zeros(p) if z is None else np.asarray(z, dtype=float),
                "measured": int(z is not None),
                "time": np.array([self._i * self.h])}
