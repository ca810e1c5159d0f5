#!/usr/bin/env python3
"""Pybotics 3.1.2 forward-kinematics check and timing for the nominal iiwa 7 R800.

Run through scripts/pybotics_fk.sh, which sets up the pinned virtualenv. Checks the flange
position against the golden values of tests/kinematics.rs (scripts/golden_fk.py), then times
robot.fk(q) on random joint vectors. Exits non-zero if a check fails.
"""
import argparse
import platform
import statistics
import sys
import timeit
from importlib.metadata import version

import numpy as np
from pybotics.robot import Robot

# Modified DH (Craig), one row per joint: [alpha_{i-1}, a_{i-1}, theta_i offset, d_i], mm and rad.
# This is exactly the column order of pybotics' MDHLink(alpha, a, theta, d), and its revolute
# links add q (in radians) to theta: T_i = RotX(alpha) TransX(a) RotZ(theta + q) TransZ(d).
MDH = np.array([
    [0.0, 0.0, 0.0, 340.0],
    [-1.5707963267948966, 0.0, 0.0, 0.0],
    [1.5707963267948966, 0.0, 0.0, 400.0],
    [1.5707963267948966, 0.0, 0.0, 0.0],
    [-1.5707963267948966, 0.0, 0.0, 400.0],
    [-1.5707963267948966, 0.0, 0.0, 0.0],
    [1.5707963267948966, 0.0, 0.0, 126.0],
])

# iiwa 7 R800 joint limits, degrees. Robot.fk() itself never checks limits (only the
# Robot.joints setter and ik() use them); they are set so the model matches the robot.
LIMITS_DEG = np.array([170, 120, 170, 120, 170, 120, 175], dtype=float)

# (q in rad, expected flange position in mm), from scripts/golden_fk.py.
CASES = [
    ("zero", np.zeros(7), (0.0, 0.0, 1266.0)),
    ("degrees_10_to_70", np.radians([10, 20, 30, 40, 50, 60, 70]),
     (43.852231450803, -42.580811132798, 1178.063874802971)),
    ("mixed", np.array([0.5, -1.2, 2.1, -1.9, 0.3, 1.7, -2.9]),
     (-320.92780994988318, 122.68525657221902, 216.62640579509135)),
]
TOL_MM = 1e-9


def cpu_model():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="timed repeats (default 5)")
    ap.add_argument("--number", type=int, default=20_000, help="fk calls per repeat")
    ap.add_argument("--seed", type=int, default=42, help="seed of the random joint vectors")
    args = ap.parse_args()

    # No tool and world frame at identity are Robot's defaults.
    robot = Robot.from_parameters(MDH)
    limits = np.radians(LIMITS_DEG)
    robot.joint_limits = np.array([-limits, limits])

    print(f"Python {platform.python_version()}, numpy {np.__version__}, "
          f"pybotics {version('pybotics')}")
    print(f"CPU: {cpu_model()}")

    # (a) Correctness.
    ok = True
    for name, q, expected in CASES:
        p = robot.fk(q)[:3, 3]
        err = float(np.max(np.abs(p - np.array(expected))))
        good = err <= TOL_MM
        ok &= good
        print(f"check {name:<17} flange = ({p[0]:.12f}, {p[1]:.12f}, {p[2]:.12f}) mm, "
              f"max error {err:.1e} mm {'ok' if good else 'FAIL'}")
    if not ok:
        print(f"FAIL: flange position off by more than {TOL_MM} mm", file=sys.stderr)
        return 1

    # (b) Timing: cycle through a fixed pool of random joint vectors inside the limits.
    rng = np.random.default_rng(args.seed)
    pool = [rng.uniform(-limits, limits) for _ in range(1024)]
    state = {"i": 0}

    def call():
        i = state["i"]
        state["i"] = (i + 1) & 1023
        robot.fk(pool[i])

    # Cost of the harness alone (index bookkeeping), measured the same way and subtracted.
    def empty():
        i = state["i"]
        state["i"] = (i + 1) & 1023
        pool[i]

    timeit.repeat(call, repeat=1, number=args.number)  # warm-up
    raw = timeit.repeat(call, repeat=args.repeats, number=args.number)
    base = min(timeit.repeat(empty, repeat=args.repeats, number=args.number))
    per_call = sorted((t - base) / args.number * 1e6 for t in raw)
    best, median = per_call[0], statistics.median(per_call)

    print(f"timing: {args.repeats} repeats x {args.number} calls of robot.fk(q), "
          f"seed {args.seed}, harness overhead {base / args.number * 1e6:.3f} us/call subtracted")
    print(f"per call: best {best:.2f} us, median {median:.2f} us")
    print(f"pybotics_fk_us median={median:.3f} best={best:.3f} calls={args.repeats * args.number}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
