"""Run ``deploy.drive`` in its own process against the fake brick, for signal tests.

    python tests/fault_driver.py SENT.json LINK_DELAY_S -- [deploy.drive options]

The policy (``--policy fake``) is a constant P = (0.7, 0.2, 0.1) and the camera an endless
fake source, so the run only ends by a signal. Whatever happens, the telegrams the fake brick
received are written to ``SENT.json`` (hex strings) before the process exits.
"""

import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import deploy.camera  # noqa: E402
import deploy.runtime  # noqa: E402
from deploy import drive  # noqa: E402
from deploy.fake_nxt import FakeBackend, FakeSock  # noqa: E402


class ConstantPolicy:
    runtime = "fake"
    metadata = {"model": "constant"}

    def predict(self, frames: np.ndarray) -> np.ndarray:
        return np.tile([0.7, 0.2, 0.1], (len(frames), 1))


class EndlessSource:
    finite = False
    labels = None

    def read(self):
        time.sleep(0.005)
        return True, np.full((90, 160, 3), 100, np.uint8)

    def release(self) -> None:
        pass


def main() -> int:
    out, delay = Path(sys.argv[1]), float(sys.argv[2])
    argv = sys.argv[sys.argv.index("--") + 1:]
    deploy.runtime.load_policy = lambda path, threads=None: ConstantPolicy()
    deploy.camera.open_source = lambda spec, width=None, height=None: EndlessSource()
    sock = FakeSock()
    sock.delay_s = delay
    try:
        print("fault_driver: starting", file=sys.stderr, flush=True)
        return drive.run(drive.build_parser().parse_args(argv), backends=[FakeBackend(sock)])
    finally:
        out.write_text(json.dumps([p.hex() for p in sock.sent]))


if __name__ == "__main__":
    sys.exit(main())
