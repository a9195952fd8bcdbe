#!/usr/bin/env python3
"""How many CPUs the other processes leave idle, measured over a second from /proc/stat.

    spare_cpus.py             prints the idle CPUs, e.g. 1.93
    spare_cpus.py --workers   prints the pytest workers scripts/test.sh uses: 2 when at least
                              1.5 CPUs (of 2 or more) are idle, else 1; a one-line reason on stderr
"""
import os
import sys
import time

SPARE_FOR_TWO = 1.5   # idle CPUs needed for the second worker (the graph's tests use about 1.1)


def _times():
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    idle = v[3] + (v[4] if len(v) > 4 else 0)          # idle + iowait
    return sum(v[:8]), idle


def idle_cpus(seconds: float = 1.0) -> float:
    """CPUs idle on average over ``seconds`` (0 … os.cpu_count())."""
    t0, i0 = _times()
    time.sleep(seconds)
    t1, i1 = _times()
    return (os.cpu_count() or 1) * (i1 - i0) / max(t1 - t0, 1)


def main(argv) -> int:
    try:
        spare = idle_cpus()
    except OSError:                                        # no /proc: one worker
        spare = 0.0
    if "--workers" not in argv:
        print(f"{spare:.2f}")
        return 0
    n = 2 if (os.cpu_count() or 1) >= 2 and spare >= SPARE_FOR_TWO else 1
    print(f"[test] {n} worker{'s' if n > 1 else ''}: {spare:.2f} of {os.cpu_count()} CPUs idle", file=sys.stderr)
    print(n)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
