"""Fault injection against the fake NXT brick and fake cameras (issue 13, defects 1-10).

Every case ends either with the last command on every motor port being "off" (power 0, mode
IDLE, run state IDLE) or with the documented exit code before any motor command was sent.
"""

import errno
import json
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_deploy_brick import decode  # noqa: E402
from test_deploy_camera import FakeSource  # noqa: E402
from test_deploy_support import write_policies  # noqa: E402

import deploy.camera  # noqa: E402
import deploy.catalog  # noqa: E402
import deploy.keys  # noqa: E402
import deploy.runtime  # noqa: E402
from deploy import drive as drive_cli  # noqa: E402
from deploy import record as record_cli  # noqa: E402
from deploy.brick import MotorDrive  # noqa: E402
from deploy.catalog import CatalogWriter, read_catalog  # noqa: E402
from deploy.fake_nxt import FakeBackend, FakeSock  # noqa: E402
from deploy.spec import ExitCode  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PORTS = (1, 2)  # B = left, C = right


def last_per_port(sock: FakeSock) -> dict[int, dict]:
    out = {}
    for packet in sock.sent:
        d = decode(packet)
        if d["op"] == "out":
            out[d["port"]] = d
    return out


def assert_all_off(sock: FakeSock) -> None:
    last = last_per_port(sock)
    assert sorted(last) == sorted(PORTS), last
    for port, d in last.items():
        assert (d["power"], d["mode"], d["run"]) == (0, 0, 0), f"port {port} left at {d}"


def assert_no_motor_command(sock: FakeSock) -> None:
    assert last_per_port(sock) == {}


class ConstantPolicy:
    runtime = "fake"

    def __init__(self, probs) -> None:
        self.probs = np.asarray(probs, dtype=np.float64)
        self.metadata = {"model": "fake"}

    def predict(self, frames: np.ndarray) -> np.ndarray:
        return np.tile(self.probs, (len(frames), 1))


@pytest.fixture(scope="module")
def binarize_policies(tmp_path_factory) -> tuple[Path, Path]:
    """policy.pt and policy.npz of one small random SPN on binarized frames (a histogram method)."""
    return write_policies(tmp_path_factory.mktemp("policy"), "binarize")


@pytest.fixture
def fake_camera(monkeypatch):
    monkeypatch.setattr(deploy.camera, "open_source", lambda spec, width=None, height=None: FakeSource(delay=0.002))


def drive_args(*extra: str) -> list[str]:
    return ["--policy", "fake.npz", "--camera", "0", "--log", "", "--window", "off", "--keys", "none", *extra]


# ---------------------------------------------------------------- 1: a second Ctrl-C during motors-off
def test_second_sigint_during_shutdown_leaves_every_motor_off(tmp_path: Path) -> None:
    sent = tmp_path / "sent.json"
    proc = subprocess.Popen([sys.executable, str(REPO / "tests" / "fault_driver.py"), str(sent), "0.2", "--"]
                            + drive_args(), cwd=REPO, stderr=subprocess.PIPE, text=True)
    try:
        assert "starting" in proc.stderr.readline()
        time.sleep(1.5)  # the first command (2 telegrams at 0.2 s each) is out, the loop holds it
        proc.send_signal(signal.SIGINT)
        time.sleep(0.1)  # lands while the first port's "off" is on the (slow) link
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(20)
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc == ExitCode.SIGINT, err
    assert "Traceback" not in err, err
    sock = FakeSock()
    sock.sent = [bytes.fromhex(h) for h in json.loads(sent.read_text())]
    assert [(d["port"], d["power"]) for d in map(decode, sock.sent) if d["op"] == "out"][:2] == [(1, 60), (2, 60)]
    assert_all_off(sock)


def test_stop_tries_every_port_whatever_raises() -> None:
    import nxt.locator

    sock = FakeSock()
    drive = MotorDrive(nxt.locator.find(backends=[FakeBackend(sock)], config=None))
    drive.send(0)
    calls = []
    real_off = drive._off

    def off(port):
        calls.append(port)
        if len(calls) == 1:
            raise KeyboardInterrupt  # e.g. a Ctrl-C that was not deferred
        real_off(port)

    drive._off = off
    with pytest.raises(KeyboardInterrupt):
        drive.close()
    assert len(calls) == 2 and sock.closed  # the second port was still turned off, the brick released
    assert last_per_port(sock)[2]["power"] == 0


# ---------------------------------------------------------------- 2 + 10: code in a label pickle
class Payload:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def payload_recording(tmp_path: Path) -> tuple[Path, Path]:
    folder = tmp_path / "rec" / "s"
    folder.mkdir(parents=True)
    cv2.imwrite(str(folder / "0.png"), np.full((90, 160, 3), 90, np.uint8))
    marker = tmp_path / "PWNED"
    (tmp_path / "rec" / "s_pickle").write_bytes(pickle.dumps({"0": "up", "1": Payload(marker)}, protocol=2))
    return folder, marker


def test_refused_pickle_runs_nothing_and_exits_9(tmp_path: Path, capsys, monkeypatch) -> None:
    from spn_torch.lane.data import DataError, RefusedLabelPickle, load_pi_car_recording

    folder, marker = payload_recording(tmp_path)
    with pytest.raises(RefusedLabelPickle, match=r"s_pickle: label pickle refused: it refers to posix\.system"):
        load_pi_car_recording(tmp_path / "rec")
    assert issubclass(RefusedLabelPickle, DataError)
    monkeypatch.setattr(deploy.runtime, "load_policy", lambda path, threads=None: ConstantPolicy([0.7, 0.2, 0.1]))
    sock = FakeSock()
    args = drive_cli.build_parser().parse_args(drive_args("--camera", str(folder)))
    assert drive_cli.run(args, backends=[FakeBackend(sock)]) == ExitCode.REFUSED_DATA
    err = capsys.readouterr().err
    assert "s_pickle: label pickle refused" in err and "exit 9 REFUSED_DATA" in err
    assert not marker.exists()
    assert_no_motor_command(sock)


# ---------------------------------------------------------------- 3: setup after the brick opened
def test_log_that_is_a_directory_is_refused_before_the_brick(tmp_path: Path, capsys, monkeypatch, fake_camera) -> None:
    monkeypatch.setattr(deploy.runtime, "load_policy", lambda path, threads=None: ConstantPolicy([0.7, 0.2, 0.1]))
    sock = FakeSock()
    args = drive_cli.build_parser().parse_args(drive_args("--log", str(tmp_path)))
    assert drive_cli.run(args, backends=[FakeBackend(sock)]) == ExitCode.BAD_ARGUMENT
    assert "cannot open the decision log" in capsys.readouterr().err
    assert sock.sent == [] and not sock.closed  # never opened


def test_setup_failure_after_the_brick_opened_stops_and_releases(capsys, monkeypatch, fake_camera) -> None:
    monkeypatch.setattr(deploy.runtime, "load_policy", lambda path, threads=None: ConstantPolicy([0.7, 0.2, 0.1]))

    def broken_start(self):
        raise RuntimeError("camera thread could not start")

    monkeypatch.setattr(deploy.camera.Camera, "start", broken_start)
    sock = FakeSock()
    assert drive_cli.run(drive_cli.build_parser().parse_args(drive_args()), backends=[FakeBackend(sock)]) == ExitCode.ERROR
    assert "setup failed: RuntimeError: camera thread could not start" in capsys.readouterr().err
    assert_all_off(sock)
    assert sock.closed


# ---------------------------------------------------------------- 4: outputs that are not probabilities
@pytest.mark.parametrize("probs", [[5.0, -3.0, -1.0], [0.5, 0.4, 0.4], [0.2, 0.2], [np.nan, 0.5, 0.5]])
def test_non_probabilities_stop_with_exit_7(probs, capsys, monkeypatch, fake_camera) -> None:
    monkeypatch.setattr(deploy.runtime, "load_policy", lambda path, threads=None: ConstantPolicy(probs))
    sock = FakeSock()
    args = drive_cli.build_parser().parse_args(drive_args("--confidence-floor", "0.9"))
    assert drive_cli.run(args, backends=[FakeBackend(sock)]) == ExitCode.POLICY_FAILED
    assert "POLICY_FAILED" in capsys.readouterr().err
    assert_all_off(sock)
    assert all(d["power"] == 0 for d in map(decode, sock.sent[1:]))  # never drove on them


# ---------------------------------------------------------------- 5: corrupt policy.npz
def test_truncated_or_bit_flipped_npz_exits_2(tmp_path: Path, capsys, binarize_policies) -> None:
    raw = binarize_policies[1].read_bytes()
    flipped = bytearray(raw)
    flipped[len(raw) // 2] ^= 0xFF
    for name, data in (("truncated.npz", raw[: len(raw) // 2]), ("flipped.npz", bytes(flipped))):
        (tmp_path / name).write_bytes(data)
        sock = FakeSock()
        args = drive_cli.build_parser().parse_args(["--policy", str(tmp_path / name), "--log", ""])
        assert drive_cli.run(args, backends=[FakeBackend(sock)]) == ExitCode.BAD_POLICY
        err = capsys.readouterr().err
        assert name in err and "exit 2 BAD_POLICY" in err and "Traceback" not in err
        assert sock.sent == []


# ---------------------------------------------------------------- 6: the recorder on a full disk
class FullDisk:
    """``open`` for deploy.catalog whose writes fail with ENOSPC once ``budget`` bytes are used
    (the last write goes in partly, as a real full disk does)."""

    def __init__(self, budget: int) -> None:
        self.budget = budget
        self.failures = 0

    def __call__(self, path, mode="r", buffering=-1):
        return _BudgetFile(open(path, mode, buffering=buffering), self)


class _BudgetFile:
    def __init__(self, f, disk: FullDisk) -> None:
        self.f, self.disk = f, disk

    def write(self, data) -> int:
        data = bytes(data)
        if len(data) > self.disk.budget:
            self.f.write(data[: self.disk.budget])
            self.f.flush()
            self.disk.budget = 0
            self.disk.failures += 1
            raise OSError(errno.ENOSPC, "No space left on device")
        self.disk.budget -= len(data)
        return self.f.write(data)

    def __getattr__(self, name):
        return getattr(self.f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.f.close()


class DriveKeys:
    """Stands in for the terminal: 'up' once, then nothing (the recorder keeps driving)."""

    def __init__(self, fd=None) -> None:
        self.sent = False

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass

    def poll(self, timeout: float = 0.0) -> list[str]:
        if self.sent:
            return []
        self.sent = True
        return ["up"]


def test_recorder_on_a_full_disk_stops_cleanly(tmp_path: Path, capsys, monkeypatch) -> None:
    disk = FullDisk(budget=6000)
    monkeypatch.setattr(deploy.catalog, "open", disk, raising=False)
    monkeypatch.setattr(deploy.keys, "TerminalKeys", DriveKeys)
    monkeypatch.setattr(deploy.camera, "open_source", lambda spec, width=None, height=None: FakeSource(n=400, finite=True))
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    sock = FakeSock()
    args = record_cli.build_parser().parse_args(["--camera", "0", "--out", str(tmp_path / "rec"), "--session", "s",
                                                 "--keys", "stdin", "--fps", "1000", "--no-fsync"])
    assert record_cli.run(args, backends=[FakeBackend(sock)]) == ExitCode.STORAGE_FAILED
    err = capsys.readouterr().err
    assert "stopped: recording stopped, cannot write" in err and "exit 10 STORAGE_FAILED" in err
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    assert disk.failures >= 2  # the frame that did not fit, then the closing manifest
    session = tmp_path / "rec" / "s"
    assert not list(session.glob("*.tmp")) and not list(session.glob("images/*.tmp"))
    images = sorted(session.glob("images/*.png"))
    assert images and all(p.stat().st_size > 0 for p in images)
    frames, labels, report = read_catalog(session)
    assert report.skipped == [] and len(labels) == len(images) > 0  # every flushed frame, nothing partial
    assert json.loads((session / "manifest.json").read_text())["closed"] is False
    assert_all_off(sock)


def test_recorder_that_cannot_create_its_session_stops_the_brick(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.setattr(deploy.keys, "TerminalKeys", DriveKeys)
    monkeypatch.setattr(deploy.camera, "open_source", lambda spec, width=None, height=None: FakeSource(n=10, finite=True))
    (tmp_path / "file").write_text("not a folder")
    sock = FakeSock()
    args = record_cli.build_parser().parse_args(["--camera", "0", "--out", str(tmp_path / "file"), "--session", "s",
                                                 "--keys", "stdin"])
    assert record_cli.run(args, backends=[FakeBackend(sock)]) == ExitCode.STORAGE_FAILED
    assert "cannot open the session for writing" in capsys.readouterr().err
    assert_all_off(sock)
    assert sock.closed


# ---------------------------------------------------------------- 7: resume after a crash
def test_resume_after_a_crash_loses_no_frame(tmp_path: Path) -> None:
    imgs = np.random.default_rng(0).integers(0, 256, (4, 45, 80, 3), dtype=np.uint8)
    w = CatalogWriter(tmp_path / "s", durable=False)
    w.append(imgs[0], "up")
    w.append(imgs[1], "left")
    w.close()
    with open(tmp_path / "s" / "catalog.jsonl", "ab") as f:
        f.write(b'{"index": 2, "image": "images/000002.png", "la')  # the crash cut this line
    w = CatalogWriter(tmp_path / "s", durable=False)
    assert w.dropped == {"catalog.jsonl": b'{"index": 2, "image": "images/000002.png", "la'}
    assert w.append(imgs[2], "right") == 2
    w.close()
    frames, labels, report = read_catalog(tmp_path / "s")
    assert labels.tolist() == [0, 1, 2] and report.skipped == []
    np.testing.assert_array_equal(frames, imgs[:3])
    # a complete last record that only lost its newline is kept
    raw = (tmp_path / "s" / "catalog.jsonl").read_bytes()
    (tmp_path / "s" / "catalog.jsonl").write_bytes(raw.rstrip(b"\n"))
    w = CatalogWriter(tmp_path / "s", durable=False)
    assert w.dropped == {} and w.append(imgs[3], "up") == 3
    w.close()
    assert read_catalog(tmp_path / "s")[1].tolist() == [0, 1, 2, 0]


# ---------------------------------------------------------------- 8: paths that leave the session
def test_catalog_paths_outside_the_session_are_refused(tmp_path: Path) -> None:
    outside = tmp_path / "secret.png"
    cv2.imwrite(str(outside), np.zeros((45, 80, 3), np.uint8))
    w = CatalogWriter(tmp_path / "s", durable=False)
    w.append(np.full((45, 80, 3), 7, np.uint8), "up")
    w.close()
    with open(tmp_path / "s" / "catalog.jsonl", "a") as f:
        f.write(json.dumps({"index": 1, "image": str(outside), "label": "up"}) + "\n")
        f.write(json.dumps({"index": 2, "image": "../secret.png", "label": "up"}) + "\n")
        f.write(json.dumps({"index": 3, "image": "images/../../secret.png", "label": "up"}) + "\n")
    frames, labels, report = read_catalog(tmp_path / "s")
    assert len(labels) == 1 and int(frames[0, 0, 0, 0]) == 7
    reasons = [why for _, _, why in report.skipped]
    assert len(reasons) == 3 and "is absolute" in reasons[0] and all("'..'" in r for r in reasons[1:])


def test_record_session_outside_out_is_refused(tmp_path: Path, capsys) -> None:
    sock = FakeSock()
    args = record_cli.build_parser().parse_args(["--out", str(tmp_path / "rec"), "--session", "../../x",
                                                 "--camera", "0", "--keys", "stdin"])
    assert record_cli.run(args, backends=[FakeBackend(sock)]) == ExitCode.BAD_ARGUMENT
    assert "--session '../../x': must be a plain folder name" in capsys.readouterr().err
    assert not (tmp_path.parent / "x").exists() and not (tmp_path / "rec").exists()
    assert sock.sent == []


# ---------------------------------------------------------------- 9: empty batches
def test_empty_batch_gives_zero_rows_in_both_runtimes(binarize_policies) -> None:
    import torch

    from deploy.numpy_preprocess import VALID_METHODS, preprocess
    from deploy.runtime import load_policy
    from spn_torch.lane.preprocess import Preprocess

    empty = np.zeros((0, 45, 80, 3), np.uint8)
    for method in VALID_METHODS:
        assert preprocess(empty, method).shape == (0, 3600), method
        assert tuple(Preprocess(method)(torch.from_numpy(empty)).shape) == (0, 3600), method
    for path in binarize_policies:
        assert load_policy(path).predict(empty).shape == (0, 3), path.suffix


# ---------------------------------------------------------------- 10: options reported as what they are
@pytest.mark.parametrize("argv,needle", [
    (["--left-port", "Z"], "argument --left-port: must be a motor port A, B or C, got 'Z'"),
    (["--mailbox-codes", "1,2"], "argument --mailbox-codes: must be 4 comma-separated bytes 0..255"),
    (["--forward-power", "150"], "argument --forward-power: must be an integer power in -100..100, got '150'"),
    (["--confidence-floor", "1.5"], "argument --confidence-floor: must be a number in [0, 1], got '1.5'"),
])
def test_bad_option_values_exit_8_naming_the_option(argv, needle, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        drive_cli.build_parser().parse_args(["--policy", "p.npz", *argv])
    assert exc.value.code == ExitCode.BAD_ARGUMENT
    assert needle in capsys.readouterr().err


def test_same_port_twice_is_a_bad_argument_not_a_missing_brick(capsys, monkeypatch, fake_camera) -> None:
    monkeypatch.setattr(deploy.runtime, "load_policy", lambda path, threads=None: ConstantPolicy([0.7, 0.2, 0.1]))
    sock = FakeSock()
    args = drive_cli.build_parser().parse_args(drive_args("--left-port", "c", "--right-port", "C"))
    assert drive_cli.run(args, backends=[FakeBackend(sock)]) == ExitCode.BAD_ARGUMENT
    assert "left and right motor ports are both 'C'" in capsys.readouterr().err
    assert sock.sent == []
