"""How well the device-side local model renders the simulation's force (ROS-free).

    python -m deform_sim_ros.bench.local_model [--scene sphere_fem] [--lags 1,2,5,10]

Runs the scene's Simulation at 1 kHz under the scripted ``press`` and ``stroke`` motions
(:mod:`deform_sim_ros.ros.trajectories`, 5 mm deep, 1 s cycles). The device side receives the
simulation's result for step k − L (L steps of transport and physics delay) and renders, for
the device pose of step k, (a) the zero-order hold of that force and (b) the local model
(:class:`deform_sim_ros.ros.local_model.LocalContactModel`); both are compared with the
simulation's force at step k — "the simulation's force at the same instant". Prints, per lag,
the RMS error over the motion relative to the peak force, for both.
"""
from __future__ import annotations

import argparse

import numpy as np

from ..core import Simulation, load_scene
from ..ros.local_model import DEFAULT_EXPONENT, LocalContactModel
from ..ros.trajectories import Motion


def run(scene="sphere_fem", kind="press", lag: int = 2, seconds: float = 2.0, depth: float = 0.005,
        period: float = 1.0, exponent: float = DEFAULT_EXPONENT) -> dict:
    """{'rms_local', 'rms_hold', 'peak'} (N) for one motion and one lag (steps)."""
    sc = load_scene(scene)
    sim = Simulation(sc)
    b = sc.body
    motion = Motion(kind=kind, center=tuple(b.center), radius=b.radius, probe_radius=sc.contact.probe_radius,
                    depth=depth, period=period, stroke_angle=0.3)
    n = int(round(seconds / sim.dt))
    dev = np.array([motion.world(k * sim.dt) for k in range(n)])
    hist = []
    truth = np.empty((n, 3))
    for k in range(n):
        sim.set_probe(dev[k])
        sim.step(1)
        active, nrm, d, f = sim.contact_info()
        hist.append((active, nrm, d, f))
        truth[k] = f
    model = LocalContactModel(depth_max=sc.contact.max_depth or sc.contact.probe_radius,
                              v_max=sc.contact.max_speed, exponent=exponent)
    local = np.zeros((n, 3))
    hold = np.zeros((n, 3))
    for k in range(n):
        j = k - lag
        if j >= 0:
            active, nrm, d, f = hist[j]
            model.update(j * sim.dt, active, nrm, d, f, dev[j])
            hold[k] = f
            local[k] = model.render(k * sim.dt, dev[k])
    peak = float(np.max(np.linalg.norm(truth, axis=1)))
    err = lambda a: float(np.sqrt(np.mean(np.sum((a - truth) ** 2, axis=1))))
    return {"rms_local": err(local), "rms_hold": err(hold), "peak": peak}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="sphere_fem")
    ap.add_argument("--lags", default="1,2,5,10", help="transport + physics lag, steps (ms at 1 kHz)")
    ap.add_argument("--exponents", default=str(DEFAULT_EXPONENT), help="power laws p to compare, comma-separated")
    a = ap.parse_args(argv)
    print(f"{'motion':>7} {'lag ms':>6} {'p':>4} {'peak N':>7} {'hold RMS/peak':>14} {'local RMS/peak':>15}")
    for kind in ("press", "stroke"):
        for lag in (int(x) for x in a.lags.split(",")):
            for p in (float(x) for x in a.exponents.split(",")):
                r = run(a.scene, kind, lag, exponent=p)
                print(f"{kind:>7} {lag:>6} {p:>4g} {r['peak']:>7.3f} {100 * r['rms_hold'] / r['peak']:>13.2f}% "
                      f"{100 * r['rms_local'] / r['peak']:>14.2f}%", flush=True)


if __name__ == "__main__":
    main()
