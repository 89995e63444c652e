"""End-to-end decision latency of the driver loop with a fake camera and a fake NXT brick.

    python benchmarks/bench_driver.py [--decisions 200] [--policy policy.pt --policy policy.npz]

Without ``--policy`` it builds a random SPN policy (q4, 3 mixture components over 3601
variables) with the test helper and measures both runtimes. Reports, per runtime, medians
over the decisions of one driver run: the policy's own time inside the loop (``policy_ms`` of
the decision log), the loop's latency from frame taken to command sent (which contains the
policy time), the overhead (latency minus policy time, per decision; median and p99), the
wall time per decision of the whole run, and that minus the policy time. All figures come from
the same run, so the policy time can never exceed the latency it is part of.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import nxt.locator

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from deploy.brick import MotorDrive  # noqa: E402
from deploy.camera import Camera  # noqa: E402
from deploy.driver import Driver, SafetyConfig  # noqa: E402
from deploy.fake_nxt import FakeBackend, FakeSock  # noqa: E402
from deploy.runtime import load_policy  # noqa: E402


class MemorySource:
    """A live-like camera: random 90x160 frames from memory, never ends."""

    finite = False
    labels = None

    def __init__(self, n: int = 64) -> None:
        self.frames = np.random.default_rng(0).integers(0, 256, (n, 90, 160, 3), dtype=np.uint8)
        self.i = 0

    def read(self):
        self.i += 1
        return True, self.frames[self.i % len(self.frames)]

    def release(self) -> None:
        pass


class Rows:
    def __init__(self) -> None:
        self.rows: list[dict] = []

    def __call__(self, row: dict, frame) -> None:
        self.rows.append(row)


def bench(path: Path, decisions: int) -> dict:
    policy = load_policy(path)
    x = MemorySource().frames[:1, ::2, ::2].copy()
    for _ in range(10):  # warm-up outside the timed run
        policy.predict(x)
    sock = FakeSock()
    drive = MotorDrive(nxt.locator.find(backends=[FakeBackend(sock)], config=None))
    rows = Rows()
    camera = Camera(MemorySource(), lockstep=True).start()
    driver = Driver(camera, policy, drive, None, SafetyConfig(max_decisions=decisions, decision_timeout=5.0),
                    on_decision=rows)
    t0 = time.perf_counter()
    driver.run()
    wall = (time.perf_counter() - t0) / decisions * 1e3
    lat = np.array([r["latency_ms"] for r in rows.rows])
    pol = np.array([r["policy_ms"] for r in rows.rows])
    over = lat - pol
    policy_ms = float(np.median(pol))
    return {"runtime": policy.runtime, "policy_median_ms": policy_ms, "latency_median_ms": float(np.median(lat)),
            "overhead_median_ms": float(np.median(over)), "overhead_p99_ms": float(np.percentile(over, 99)),
            "loop_wall_ms": wall, "loop_wall_overhead_ms": wall - policy_ms, "commands": len(sock.sent)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", action="append", type=Path, help="policy file(s); default: build a random one")
    p.add_argument("--decisions", type=int, default=200)
    args = p.parse_args()
    paths = args.policy
    if not paths:
        sys.path.insert(0, str(REPO / "tests"))
        from test_deploy_support import write_policies

        paths = list(write_policies(Path(tempfile.mkdtemp()) / "policy", "q4"))
    print(f"{'runtime':8} {'policy ms':>10} {'latency ms':>11} {'overhead ms (med/p99)':>22} "
          f"{'loop ms/decision':>17} {'loop - policy':>14}")
    for path in paths:
        r = bench(path, args.decisions)
        print(f"{r['runtime']:8} {r['policy_median_ms']:10.3f} {r['latency_median_ms']:11.3f} "
              f"{r['overhead_median_ms']:10.3f} / {r['overhead_p99_ms']:9.3f} {r['loop_wall_ms']:17.3f} "
              f"{r['loop_wall_overhead_ms']:14.3f}")


if __name__ == "__main__":
    main()
