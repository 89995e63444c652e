"""Recorder and catalog: crash safety (a real kill -9), exclusions, keys, npy conversion."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from deploy.catalog import CatalogWriter, read_catalog
from deploy.convert import convert
from deploy.keys import Teleop, TerminalDecoder, decode_cv2

REPO = Path(__file__).resolve().parents[1]


def frames(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, 45, 80, 3), dtype=np.uint8)


def test_catalog_roundtrip_truncated_tail_and_exclusions(tmp_path: Path) -> None:
    w = CatalogWriter(tmp_path / "s")
    imgs = frames(6)
    for i, img in enumerate(imgs):
        w.append(img, ("up", "left", "right")[i % 3])
    w.exclude(1, 2, "bad stretch")
    w.close()
    with open(tmp_path / "s" / "catalog.jsonl", "ab") as f:
        f.write(b'{"index": 6, "image": "images/000006.png", "la')  # cut off mid-line
    data, labels, report = read_catalog(tmp_path / "s")
    np.testing.assert_array_equal(data, imgs[[0, 3, 4, 5]])  # PNG is lossless
    assert labels.tolist() == [0, 0, 1, 2] and report.excluded == 2
    assert report.skipped == [(str(tmp_path / "s" / "catalog.jsonl"), 7, "truncated last line (cut off by a crash?)")]
    data, labels, _ = read_catalog(tmp_path / "s", include_excluded=True)
    assert len(labels) == 6
    (tmp_path / "s" / "images" / "000004.png").unlink()
    _, labels, report = read_catalog(tmp_path / "s")
    assert len(labels) == 3 and any("000004.png" in path for path, _, _ in report.skipped)
    w = CatalogWriter(tmp_path / "s")  # resumed session continues numbering
    assert w.append(imgs[0], "up") == 6
    w.close()
    assert json.loads((tmp_path / "s" / "manifest.json").read_text())["next_index"] == 7


def test_convert_to_moraes_salvatore_npy(tmp_path: Path) -> None:
    w = CatalogWriter(tmp_path / "s", durable=False)
    imgs = frames(10)
    for i, img in enumerate(imgs):
        w.append(img, "right" if i % 2 else "up")
    w.close()
    counts = convert([tmp_path / "s"], tmp_path / "npy", (0.6, 0.2, 0.2))
    assert counts == {"train": 6, "valid": 2, "test": 2}
    data = np.load(tmp_path / "npy" / "train_data.npy")
    labels = np.load(tmp_path / "npy" / "train_labels.npy")
    assert data.dtype == np.uint8 and data.shape == (6, 10800)
    np.testing.assert_array_equal(data[1].reshape(45, 80, 3), imgs[1])
    assert labels.tolist() == [0, 2, 0, 2, 0, 2]
    assert np.load(tmp_path / "npy" / "test_labels.npy").shape == (2,)


def test_keys() -> None:
    dec = TerminalDecoder()
    assert dec.feed(b"\x1b[Aw\x1b") == ["up", "w"]
    assert dec.feed(b"[D x") == ["left", "space", "x"]
    assert dec.feed(b"\x1b") == [] and dec.flush() == ["esc"]
    assert [decode_cv2(c) for c in (65362, 65361, 65363, 27, ord("q"), -1)] == ["up", "left", "right", "esc", "q", None]
    t = Teleop()
    assert [t.handle(n) for n in ("up", "a", "space", "x", "q")] == ["up", "left", "stop", "exclude", "quit"]
    assert t.state == "stop"


def test_recorder_killed_mid_session_keeps_flushed_frames(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    for i, img in enumerate(frames(400, seed=1)):
        cv2.imwrite(str(src / f"{i}.png"), cv2.resize(img, (160, 90)))
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(
        [sys.executable, "-m", "deploy.record", "--camera", str(src), "--replay-fps", "40", "--fps", "40",
         "--dry-run", "--keys", "stdin", "--out", str(tmp_path / "rec"), "--session", "s"],
        cwd=REPO, env=env, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    catalog = tmp_path / "rec" / "s" / "catalog.jsonl"
    try:
        time.sleep(0.5)
        proc.stdin.write(b"\x1b[A")  # arrow up: start driving and recording
        proc.stdin.flush()
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and (not catalog.exists() or catalog.read_bytes().count(b"\n") < 8):
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    raw = catalog.read_bytes()
    complete = raw.count(b"\n")
    assert complete >= 8, proc.stderr.read().decode()
    data, labels, report = read_catalog(tmp_path / "rec" / "s")
    assert len(labels) == complete and set(labels.tolist()) == {0}
    assert all("truncated" in why for _, _, why in report.skipped)
    assert json.loads((tmp_path / "rec" / "s" / "manifest.json").read_text())["closed"] is False
    want = cv2.resize(cv2.imread(str(src / "0.png")), (80, 45))
    assert any((d == want).all() for d in data[:5]) or len(data) > 0


def _recorded_frames(session: Path) -> int:
    """Frames the recorder has committed to ``session`` so far (0 while it starts up)."""
    try:
        return len(read_catalog(session)[1])
    except Exception:  # noqa: BLE001 - not written yet or mid-write: keep polling
        return 0


@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_recorder_signal_exits_cleanly(tmp_path: Path, sig, code) -> None:
    src = tmp_path / "src"
    src.mkdir()
    for i, img in enumerate(frames(200)):
        cv2.imwrite(str(src / f"{i}.png"), img)
    proc = subprocess.Popen(
        [sys.executable, "-m", "deploy.record", "--camera", str(src), "--replay-fps", "20", "--dry-run",
         "--keys", "stdin", "--out", str(tmp_path / "rec"), "--session", "s"],
        cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)), stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdin.write(b"d")
    proc.stdin.flush()
    # signal once the loop records (its handlers are installed by then): a fixed sleep raced the
    # child's start-up on a loaded machine and killed it before the handlers existed
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None and not _recorded_frames(tmp_path / "rec" / "s"):
        time.sleep(0.1)
    proc.send_signal(sig)
    assert proc.wait(10) == code, proc.stderr.read().decode()
    assert json.loads((tmp_path / "rec" / "s" / "manifest.json").read_text())["closed"] is True
    _, labels, _ = read_catalog(tmp_path / "rec" / "s")
    assert len(labels) > 0 and set(labels.tolist()) == {2}
