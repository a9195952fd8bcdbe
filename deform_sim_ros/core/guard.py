"""The divergence guard's logic: what counts as a good snapshot, and how the body recovers.

A snapshot is *verified* only if its state is finite, within ten body sizes of rest, and its
energy is within what the work done on the body can explain (an energy budget, not "the last
step that did not explode": a guard that restores a state already holding 70–3 800 J diverges
again from it every step, issue 17):

    E(t) ≤ (1 + BUDGET_REL) · [E_a + (W(t) − W_a) + P_w (t − t_a) + |F(t)| δ(t)] + E_floor     (J)

* E = kinetic + elastic + gravitational potential (relative to rest) — gravity's work is in E;
* E_a, W_a, t_a: the *anchor*, the last verified state whose energy the budget explained without
  the slack (so the slack never compounds from one snapshot to the next);
* W: the tool's work on the body since rest, accumulated by the contact kernels at O(1) per
  substep from what they compute anyway (closed bodies: force × rise of the constrained
  indentation T; cloth: −F·Δp of the proxy; rises only, an upper bound), ``State.contact[C_WORK]``;
* P_w = N · C_a · 4|w|³/27: the most quadratic drag in a wind w can feed a particle (for ``aero``,
  ½ρ(C_n + C_t)·A · 4|w|³/27 over the faces' rest area A, |w| the largest mean + gust speed)
  (max over v of −C_a|v − w|(v − w)·v, at |v − w| = 2|w|/3), N free particles;
* |F| δ: what a press holds now (a linear patch pressed δ stores ½ F δ), so sliding onto a stiffer
  part at the same depth is explained;
* BUDGET_REL = 10 (symplectic Euler's measured energy oscillates by up to ~ωh of itself near the
  bound) and E_floor = 1 % of ½ M v_max² + M |g| L (M the body's mass, v_max the proxy's speed
  limit, L its size): a blow-up is orders above either.

The check runs where a snapshot is taken (every ``SNAPSHOT_EVERY`` steps: one energy evaluation,
a few µs per step amortised); a state that fails it is a divergence like a non-finite one.

Recovery (:meth:`EnergyBudget.recover`): the body goes back to the last verified snapshot — or to
rest when ``REST_AFTER`` divergences came within ``REPEAT_S`` of simulated time (the verified
state itself leads to one) — and the proxy lets go of its press over its re-acquisition time
(``contact.reacquire_time``): the force ramps to zero, then the proxy meets the device afresh.
Each recovery is counted (``Simulation.recoveries``) with its cause (``last_recovery``).
"""
from __future__ import annotations

import math

import numpy as np

from .contact import C_ACTIVE, C_DEPTH, C_FADE, C_FADE_D, C_FRESH, C_HAS_PROXY, C_IN_R, C_LAST, C_LIST_N, C_WORK

BUDGET_REL = 10.0     # slack on the explained energy (relative)
FLOOR_FRAC = 1e-2     # E_floor as a fraction of ½ M v_max² + M |g| L
REST_AFTER = 2        # this many divergences within REPEAT_S: back to rest, not to the snapshot
REPEAT_S = 1.0        # s of simulated time


class EnergyBudget:
    """The energy budget of one :class:`~.simulation.Simulation` (see the module docstring)."""

    def __init__(self, sim):
        s = sim.scene
        mass = float(np.sum(sim.mass))
        vmax = s.contact.max_speed if s.contact is not None else 0.5
        g = float(np.linalg.norm(s.forces.gravity)) if s.forces.gravity is not None else 0.0
        self.floor = FLOOR_FRAC * (0.5 * mass * vmax ** 2 + mass * g * sim.size)
        self.wind_power = 0.0
        if s.forces.drag is not None:
            w = float(np.linalg.norm(s.forces.wind))
            self.wind_power = int(np.sum(~sim.pinned)) * s.forces.drag * 4.0 * w ** 3 / 27.0
        if s.forces.aero is not None:       # per-face pressure and friction (core/aero.py), gusts included
            a = s.forces.aero
            w_mean = np.asarray(a.wind, dtype=float)
            table = getattr(sim, "_aero_table", None)
            w = float(np.max(np.linalg.norm(w_mean + table, axis=1))) if table is not None else float(np.linalg.norm(w_mean))
            X, f = sim.rest_positions, np.asarray(sim.faces)
            area = 0.5 * float(np.linalg.norm(np.cross(X[f[:, 1]] - X[f[:, 0]], X[f[:, 2]] - X[f[:, 0]]), axis=1).sum())
            self.wind_power += 0.5 * a.density * (a.normal_coefficient + a.friction_coefficient) * area * 4.0 * w ** 3 / 27.0
        self.enabled = bool(s.integrator.energy_guard)
        self.probe_radius = float(s.contact.probe_radius) if s.contact is not None else 0.0
        self.recoveries = 0
        self.last_recovery = ""
        self._recent: list[float] = []
        self.worst = 0.0          # largest E / budget seen on a verified snapshot (diagnostics)
        self.anchor(sim)

    def anchor(self, sim, energy: float | None = None) -> None:
        """Anchor the budget at the current state (a state known good: rest, set_state, reset)."""
        st = sim._state
        self.e_a = sim.energy() if energy is None else energy
        self.w_a = float(st.contact[C_WORK])
        self.t_a = sim.time

    def _held(self, sim) -> float:
        st = sim._state
        f = float(np.linalg.norm(st.probe))
        if f == 0.0:
            return 0.0
        depth = float(st.contact[C_DEPTH]) if sim.closed else self.probe_radius
        return f * max(depth, 0.0)

    def verify(self, sim):
        """None if the current state may be kept as a snapshot, else why not (a divergence)."""
        if not self.enabled:
            return None
        st = sim._state
        e = sim.energy()
        if not math.isfinite(e):
            return f"non-finite energy ({e})"
        explained = (self.e_a + (float(st.contact[C_WORK]) - self.w_a) + self.wind_power * (sim.time - self.t_a)
                     + self._held(sim))
        budget = (1.0 + BUDGET_REL) * max(explained, 0.0) + self.floor
        self.worst = max(self.worst, e / budget)
        if e > budget:
            return (f"energy grew from {self.e_a:.4g} J to {e:.4g} J, beyond the {budget:.4g} J that the work done "
                    f"on the body explains ({self.e_a:.4g} J at t={self.t_a:.4g} s + "
                    f"{float(st.contact[C_WORK]) - self.w_a:.4g} J by the tool"
                    + (f" + ≤ {self.wind_power * (sim.time - self.t_a):.4g} J by the wind" if self.wind_power else "")
                    + f", with a slack of {BUDGET_REL:g}× and {self.floor:.3g} J)")
        if e <= explained:
            self.anchor(sim, e)
        return None

    def recover(self, sim, cause: str, t: float, to_rest: bool = True) -> str:
        """Restore after a divergence detected at time ``t``: the last verified snapshot, or rest
        after repeated ones (unless ``to_rest`` is False: the adaptive bound steps the lost steps
        again with more substeps from the snapshot); start the proxy's fade. Returns where the
        body went."""
        self.recoveries += 1
        self._recent = [x for x in self._recent if t - x < REPEAT_S] + [t]
        st = sim._state
        if to_rest and len(self._recent) >= REST_AFTER:
            st.load(sim._rest_state)
            sim._good = st.copy()
            where = "rest"
        else:
            st.load(sim._good)
            where = f"the last verified state (t={sim.time:.4g} s)"
        cst = st.contact
        if sim.closed and cst[C_ACTIVE] and where != "rest":
            cst[C_FADE] = 1.0
            cst[C_FADE_D] = cst[C_DEPTH]
        else:                                   # nothing pressed (or back at rest): let go at once
            cst[C_ACTIVE] = 0.0
            cst[C_DEPTH] = 0.0
            cst[C_HAS_PROXY] = 0.0
            cst[C_LIST_N] = -1.0
            cst[C_IN_R] = -1.0
            cst[C_FRESH] = 1.0
            cst[C_LAST] = math.nan
            st.probe[:] = 0.0
        self.anchor(sim)
        self.last_recovery = f"t={t:.4g} s: {cause}; back to {where}"
        return where
