#!/usr/bin/env python3
"""sim_node's ready time with numba's cache cold (emptied: every kernel compiles) and warm (the
cache `deform-sim warm` / scripts/bootstrap.sh fills): seconds from the process start to its
"ready:" log line, medians; prints a table, writes it to --out (markdown). Each start runs on a
DDS domain of its own on loopback and is stopped with SIGINT after ready.

    .venv/bin/python scripts/bench_startup.py [--scenes sphere flag] [--warm-runs 3] [--cold-runs 1]
        [--neighbours 2] [--out docs/startup.md]

--neighbours N runs N busy loops beside the starts (the issue's "beside two busy neighbours").
Goal (issue): ≤ 10 s warm on a quiet machine, ≤ 20 s beside two busy neighbours.
"""
import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def ready_time(scene: str, cache_dir: str | None, domain: int) -> float:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain),
               PYTHONUNBUFFERED="1", PYTHONPATH=os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    else:
        env.pop("NUMBA_CACHE_DIR", None)
    with tempfile.NamedTemporaryFile("w+", suffix=".log") as log:
        t0 = time.monotonic()
        p = subprocess.Popen([sys.executable, "-m", "deform_sim_ros.nodes.sim_node", "--ros-args", "-p", f"scene:={scene}"],
                             stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        try:
            while True:
                log.seek(0)
                if "ready:" in log.read():
                    t = time.monotonic() - t0
                    break
                if p.poll() is not None:
                    log.seek(0)
                    raise RuntimeError(f"sim_node exited {p.returncode}:\n{log.read()[-2000:]}")
                if time.monotonic() - t0 > 900:
                    raise RuntimeError("no ready within 900 s")
                time.sleep(0.02)
        finally:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(20)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait(10)
    return t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["sphere", "flag"])
    ap.add_argument("--warm-runs", type=int, default=3)
    ap.add_argument("--cold-runs", type=int, default=1)
    ap.add_argument("--neighbours", type=int, default=0, help="busy loops beside the starts")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "42")))
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    subprocess.run([sys.executable, "-m", "deform_sim_ros.cli", "warm", *a.scenes], check=True, cwd=REPO,
                   env=dict(os.environ, PYTHONPATH=str(REPO)), stdout=subprocess.DEVNULL)
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(a.neighbours)]
    rows = []
    try:
        for scene in a.scenes:
            cold = []
            for _ in range(a.cold_runs):
                with tempfile.TemporaryDirectory() as d:
                    cold.append(ready_time(scene, d, a.domain))
            warm = [ready_time(scene, None, a.domain) for _ in range(a.warm_runs)]
            rows.append((scene, cold, warm))
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    load = os.getloadavg()[0]
    head = ["| scene | cold cache: ready s (median) | warm cache: ready s (median) | warm runs | goal |", "|---|---|---|---|---|"]
    goal = "≤ 20 s (two busy neighbours)" if a.neighbours >= 2 else "≤ 10 s (quiet machine)"
    for scene, cold, warm in rows:
        cold_s = f"{statistics.median(cold):.1f}" if cold else "not run"
        head.append(f"| {scene} | {cold_s} | {statistics.median(warm):.1f} | "
                    f"{', '.join(f'{w:.1f}' for w in warm)} | {goal} |")
    table = "\n".join(head)
    print(table)
    print(f"neighbours: {a.neighbours}, load average {load:.1f}, {os.cpu_count()} CPUs")
    if a.out is not None:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        old = a.out.read_text() if a.out.exists() else ""
        title = f"## sim_node ready time, {a.neighbours} busy neighbours\n"
        body = (title + "\nWritten by `scripts/bench_startup.py --neighbours " + str(a.neighbours) + "`: seconds from the "
                "process start to sim_node's `ready:` line; *cold*: numba's cache emptied (every kernel compiles), *warm*: "
                "the cache that `deform-sim warm` (run by scripts/bootstrap.sh) fills. Load average at the end "
                f"{load:.1f} on {os.cpu_count()} CPUs.\n\n" + table + "\n")
        parts = [p for p in old.split("## ") if p.strip() and not ("## " + p).startswith(title)]
        header = "# First start\n\n" if not old.startswith("# ") else ""
        keep = [("## " + p) if not p.startswith("# ") else p for p in parts]
        a.out.write_text(header + "".join(keep) + ("\n" if keep and not keep[-1].endswith("\n\n") else "") + body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
