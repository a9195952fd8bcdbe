"""The closed haptic loop of ``scripts/bench_teleop.py`` without ROS: same parts, one thread.

What runs, per 1 ms tick k (t = k·h), in the order the ROS graph runs it (network at the device:
virtual_device | channel | probe_node, sim_node):

1. the device (core/haptic_device.py, virtual_device's defaults) takes the freshest feedback that
   has arrived (older than ``feedback_timeout_s``: zero), passes it through the controller
   (ros/passivity.py) and steps under its hand, which tracks the scripted target (ros/trajectories.py);
2. its pose enters the forward delay line (ros/delay_line.py: delay, jitter·delay, loss; FIFO);
3. every pose released by now reaches probe_node's force path: the local model
   (ros/local_model.py) from the last physics tick is evaluated at it, shaped (ros/feedback.py:
   saturation, rate limit, by receive time) and sent into the return delay line; the probe pose
   goes to the simulation;
4. the simulation (core) steps once with the latest probe pose and updates the local model.

With ``network_at="sim"`` the delay lines sit between probe_node and the simulation instead
(probe pose out, local model back): probe_node renders the local model at every device pose
beside the device (model-mediated teleoperation, Mitra & Niemeyer 2008), which knows the body's
rest surface before the first touch (``mediated_prior``: the scene, as probe_node has it from
sim_node's transient-local ``deformable/scene`` before the session moves).

At zero delay the device feels the force for its pose one tick later, as in the ROS graph
(where the feedback arrives ~0.3 ms after the pose and is used at the next tick). What this loop
leaves out: DDS transport time (sub-millisecond here), the watchdog, scheduling noise, the pose
guard. ``run_loop`` returns the same trace columns as virtual_device's ``trace_file``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..core.haptic_device import DeviceParams, HandDevice
from ..ros.delay_line import DelayLine
from ..ros.feedback import ForceShaper
from ..ros.local_model import LocalContactModel, MediatedContactModel, surface_prior
from ..ros.passivity import make_controller
from ..ros.trajectories import Motion

GATE_MAX_S = 10.0
TRACE_COLUMNS = ("t", "target_x", "target_y", "target_z", "x", "y", "z", "vx", "vy", "vz",
                 "fb_x", "fb_y", "fb_z", "f_x", "f_y", "f_z", "energy_j", "alpha_n_s_per_m")


@dataclass
class LoopConfig:
    scene: object = "sphere_fem"            # scene name, path, dict or Scene
    motion: str = "press"
    seconds: float = 8.0
    period: float = 4.0                     # s per press / stroke (the bench's)
    depth: float = 0.01                     # m, target depth below the rest surface
    delay_ms: float = 0.0                   # one way
    jitter: float = 0.2                     # standard deviation / delay
    loss: float = 0.01
    seed: int = 0
    controller: str = "tdpa"
    network_at: str = "device"              # device | sim
    device: DeviceParams = DeviceParams()
    feedback_timeout_s: float = 0.1
    max_force_n: float = 3.3                # probe_node's saturation
    max_force_rate_n_per_s: float = 500.0
    stale_timeout_s: float = 0.1
    local_model_max_stiffness: float = 1.0e4
    controller_args: dict = field(default_factory=dict)   # extra keywords of make_controller
    mediated: bool = True                   # network at the sim: probe_node renders MediatedContactModel
    mediated_exponent: float = 1.5
    gate: bool = True                       # the device waits for its first feedback (ros/loop_gate.py)
    mediated_prior: bool = True             # ... knowing the body's rest surface before contact (deformable/scene)


def _sphere_of(scene):
    body = scene.body
    radius = float(body.radius) * float(getattr(body, "scale", 1.0) or 1.0)
    return tuple(body.center), radius, float(scene.contact.probe_radius)


def run_loop(cfg: LoopConfig, sim=None) -> dict:
    """One run; returns {"trace": (n, len(TRACE_COLUMNS)), "columns", "controller": the object,
    "sent", "relayed"} (poses sent by the device and released by the forward line)."""
    from ..core.scene import load_scene
    from ..core.simulation import Simulation

    scene = load_scene(cfg.scene) if sim is None else sim.scene
    if sim is None:
        sim = Simulation(scene)
    else:
        sim.reset()
    center, radius, r_tool = _sphere_of(scene)
    motion = Motion(kind=cfg.motion, center=center, radius=radius, probe_radius=r_tool, depth=cfg.depth,
                    period=cfg.period)
    h = sim.dt if abs(sim.dt - 1e-3) < 1e-12 else 1e-3
    n_sub = max(1, int(round(1e-3 / sim.dt)))
    d = cfg.delay_ms * 1e-3
    fwd = DelayLine(delay=d, jitter=cfg.jitter * d, loss=cfg.loss, seed=cfg.seed)
    back = DelayLine(delay=d, jitter=cfg.jitter * d, loss=cfg.loss, seed=cfg.seed + 1)
    dev = HandDevice(cfg.device, x=motion.device(0.0))
    ctl = make_controller(cfg.controller, h, mass_kg=cfg.device.mass_kg,
                          damping_n_s_per_m=cfg.device.viscous_n_s_per_m, **cfg.controller_args)
    if cfg.network_at == "sim" and cfg.mediated:
        model = MediatedContactModel(exponent=cfg.mediated_exponent)
        prior = surface_prior(scene) if cfg.mediated_prior else None
        if prior is not None:                       # probe_node has it from deformable/scene before it moves
            model.set_prior(*prior)
    else:
        model = LocalContactModel(k_max=cfg.local_model_max_stiffness, stale_s=cfg.stale_timeout_s)
    shaper = ForceShaper(1.0, cfg.max_force_n, cfg.max_force_rate_n_per_s)
    fb, fb_t = np.zeros(3), -math.inf
    probe = None
    n = int(round(cfg.seconds / h))
    tr = np.empty((n, len(TRACE_COLUMNS)))
    sent = relayed = 0
    vmax = float(scene.contact.max_speed)
    t0 = 0.0
    if cfg.gate:                                    # goal 1: the device moves once the loop is closed
        for kw in range(1, int(round(GATE_MAX_S / h)) + 1):
            t0 = kw * h
            sim.step(n_sub)                         # the simulation runs, no probe applied yet
            back.offer(t0, None)                    # its wrench (at the device: probe_node's zero for it)
            if back.due(t0 + 0.5 * h):
                if cfg.network_at == "sim":
                    model.alive(t0)                 # probe_node beside the device hears the simulation
                break
        else:
            raise RuntimeError(f"the loop did not close within {GATE_MAX_S} s")
    for k in range(n):
        tm = (k + 1) * h                            # the device's own clock (its trace's t)
        t = t0 + tm                                 # the session's clock
        xt = motion.device(tm)
        vt = (xt - motion.device(tm - h)) / h
        f_in = fb if t - fb_t <= cfg.feedback_timeout_s else np.zeros(3)
        v0 = dev.v.copy()
        f = ctl.step(f_in, v0)
        x = dev.step(h, xt, f, vt)
        tr[k] = (tm, *xt, *x, *dev.v, *f_in, *f, ctl.energy, ctl.alpha)
        sent += 1
        if cfg.network_at == "device":
            fwd.offer(t, x.copy())
            for p in fwd.due(t + 0.5 * h):          # released within this tick: rendered now
                relayed += 1
                fw = model.render(t, p)
                back.offer(t, np.array(shaper.shape(fw, t)))
                probe = p
            for f_new in back.due(t + 0.5 * h):
                if f_new is not None:               # (a zero of the gate: the device has feedback already)
                    fb, fb_t = f_new, t
        else:                                        # probe_node beside the device
            relayed += 1
            fw = model.render(t, x)
            fb, fb_t = np.array(shaper.shape(fw, t)), t
            fwd.offer(t, x.copy())
            for p in fwd.due(t + 0.5 * h):
                probe = p
        if probe is not None:
            sim.set_probe(probe)
        sim.step(n_sub)
        active, nrm, depth, force = sim.contact_info()
        if cfg.network_at == "device":
            if probe is not None:
                model.update(t, active, nrm, depth, force, probe.copy(), v_max=vmax)
        else:
            # before its first probe the simulation sends wrenches only (sim_node publishes
            # probe/local_model once a probe is applied): they keep the mediated model current
            back.offer(t, None if probe is None else (t, active, nrm, depth, force, probe.copy()))
            for u in back.due(t + 0.5 * h):
                if u is None:
                    model.alive(t)
                else:
                    model.update(t, u[1], u[2], u[3], u[4], u[5], v_max=vmax)
    return {"trace": tr, "columns": TRACE_COLUMNS, "controller": ctl, "sent": sent, "relayed": relayed,
            "motion": motion}
