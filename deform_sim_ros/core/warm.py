"""Fill numba's on-disk cache for the shipped scenes, so that a node's first start loads its
kernels instead of compiling them (20–110 s cold on two busy cores; ~1 s to load).

Every kernel is ``@njit(cache=True)``; numba keys a cached specialisation on the argument types,
read-only flags included, so the cache is filled by doing what the nodes do, on the same kind of
objects: each scene is built as :func:`~deform_sim_ros.core.scene.load_scene` +
:class:`~.simulation.Simulation` (as sim_node, virtual_device and ``deform-sim run`` build it),
stepped free and with the probe pressed in (the contact kernels), and asked for its energy, a
state copy set into a second instance (sim_node's shadow), its contact info and a mesh frame.

Where the cache lives (numba's rules): ``__pycache__`` beside each kernel's module when that is
writable — the source tree of a clone with ``pip install -e`` (scripts/bootstrap.sh runs
``deform-sim warm``), or ``install/lib/python3.*/site-packages/deform_sim_ros/core`` of a colcon
build, where ``ros2 run deform_sim_ros deform-sim warm`` fills it; else the user's cache directory
(``~/.cache/numba``); ``NUMBA_CACHE_DIR`` overrides both. A warm run takes seconds: each kernel is
loaded, not compiled. Entries are per source file: editing a kernel's module makes its entries
stale (they are recompiled on the next warm or start).
"""
from __future__ import annotations

import time

import numpy as np

# scenes whose set-up is itself long (a reduced model's modal precompute) are warmed only on request
SLOW_SCENES = ("sphere_l6_modal",)


def warm_scene(name: str, steps: int = 3) -> float:
    """Compile (or load) every kernel that a node stepping scene ``name`` calls; seconds taken."""
    from .scene import load_scene
    from .simulation import Simulation

    t0 = time.perf_counter()
    sim = Simulation(load_scene(name))
    shadow = Simulation(load_scene(name))
    sim.step(steps)
    sim.step(1)
    if sim.has_contact:
        X = np.asarray(sim.rest_positions)
        r = sim.scene.contact.probe_radius
        if sim.closed:                                 # onto the top, 3 mm in
            top = X[np.argmax(X[:, 2])]
            sim.set_probe(top + np.array([0.0, 0.0, r - 3e-3]))
        else:                                          # a cloth: into its middle, from +y
            mid = X[len(X) // 2]
            sim.set_probe(mid + np.array([0.0, r - 1e-2, 0.0]))
        sim.step(steps)
        sim.contact_info()
        sim.set_probe(None)
        sim.step(1)
    shadow.set_state(sim.get_state(positions=False))
    shadow.energy()
    sim.energy()
    sim.stability_margin()
    out = np.empty_like(np.asarray(sim.positions))
    sim.frame_positions(sim.frame(), out)
    sim.reset()
    return time.perf_counter() - t0


def warm(scenes=None, include_slow: bool = False, log=print) -> list[tuple[str, float]]:
    """Warm every shipped scene (or ``scenes``); a list of (scene, seconds)."""
    from .scene import shipped_scenes

    names = list(scenes) if scenes else [s for s in shipped_scenes() if include_slow or s not in SLOW_SCENES]
    out = []
    for name in names:
        dt = warm_scene(name)
        out.append((name, dt))
        if log is not None:
            log(f"warm: {name:16s} {dt:6.2f} s")
    return out
