"""The contract between training, the simulator and the robot, in one place.

Everything here is imported by ``spn_torch.lane`` (training, export, simulator) and by the
robot's modules in ``deploy/``; nothing else spells these values out.

* actions: ids ``0 = UP``, ``1 = LEFT``, ``2 = RIGHT`` (:data:`ACTIONS` is in id order);
  recorder/catalog labels are the lower-case names (:data:`LABEL_NAMES`);
* frames: uint8 ``(45, 80, 3)`` BGR (:data:`INPUT_SHAPE`); flattened, a frame is a row of
  :data:`ROW_LENGTH` bytes (the npy data set); preprocessed, :data:`NUM_PIXELS` levels in
  row-major order, and the SPN's class variable is :data:`CLASS_VAR` (the column after them);
* the policy metadata schema (:data:`SCHEMA`, :func:`check_metadata`);
* the exit codes of ``deploy.drive`` and ``deploy.record`` (:class:`ExitCode`, documented
  in docs/robot.md -- a test holds that table to this enum).
"""

from __future__ import annotations

import enum
import json
from typing import Any

SCHEMA = "spn_torch.policy/1"
ACTIONS = ("UP", "LEFT", "RIGHT")
UP, LEFT, RIGHT = 0, 1, 2
NUM_ACTIONS = len(ACTIONS)
LABEL_NAMES = tuple(a.lower() for a in ACTIONS)  # catalog / pickle labels; index = action id
FRAME_HEIGHT, FRAME_WIDTH, FRAME_CHANNELS = 45, 80, 3
INPUT_SHAPE = (FRAME_HEIGHT, FRAME_WIDTH, FRAME_CHANNELS)
INPUT_DTYPE = "uint8"
CHANNEL_ORDER = "BGR"
NUM_PIXELS = FRAME_HEIGHT * FRAME_WIDTH  # 3600 preprocessed levels per frame
ROW_LENGTH = NUM_PIXELS * FRAME_CHANNELS  # 10800 bytes per flattened frame
CLASS_VAR = NUM_PIXELS  # the SPN's class variable follows the pixel variables
NUM_VARS = NUM_PIXELS + 1


class PolicyFormatError(ValueError):
    """A policy file that is unreadable or does not match the driver's expectations."""


class ExitCode(enum.IntEnum):
    """Process exit status of ``deploy.drive`` and ``deploy.record`` (see docs/robot.md)."""

    OK = 0  # quit key, end of a replay, --max-decisions / --max-frames reached
    ERROR = 1  # unexpected exception (motors were stopped first)
    BAD_POLICY = 2  # policy file missing, unreadable, corrupt or mismatched
    NO_BRICK = 3  # no NXT brick found / could not connect
    NO_CAMERA = 4  # camera/video/folder could not be opened
    CAMERA_STALLED = 5  # no fresh frame for longer than --camera-timeout, or the camera thread failed
    BRICK_LOST = 6  # the brick disconnected / a command or the motors-off failed
    POLICY_FAILED = 7  # the policy raised or returned something that is not 3 probabilities
    BAD_ARGUMENT = 8  # an invalid command-line value (motor port, mailbox codes, session name, log path)
    REFUSED_DATA = 9  # a replay folder's label pickle holds objects/code (refused) or is unreadable
    STORAGE_FAILED = 10  # the recording could not be written (disk full, I/O error); flushed frames are kept
    SIGINT = 130  # interrupted (Ctrl-C), 128 + SIGINT
    SIGTERM = 143  # terminated, 128 + SIGTERM


def check_metadata(meta: Any, source: str) -> dict:
    """Validate policy metadata (a dict or its JSON text) against the driver's contract.

    Returns the metadata dict; raises :class:`PolicyFormatError` naming ``source`` and the field.
    """
    if isinstance(meta, (str, bytes)):
        try:
            meta = json.loads(meta)
        except json.JSONDecodeError as exc:
            raise PolicyFormatError(f"{source}: metadata is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise PolicyFormatError(f"{source}: metadata must be a JSON object, got {type(meta).__name__}")
    expected = {
        "schema": SCHEMA,
        "actions": list(ACTIONS),
        "input_shape": list(INPUT_SHAPE),
    }
    for field, want in expected.items():
        if field not in meta:
            raise PolicyFormatError(f"{source}: metadata has no field {field!r} (expected {want!r})")
        got = meta[field]
        if (list(got) if isinstance(got, (list, tuple)) else got) != want:
            raise PolicyFormatError(
                f"{source}: metadata field {field!r} is {got!r}, this driver expects {want!r}"
            )
    for field, want in (("input_dtype", INPUT_DTYPE), ("channel_order", CHANNEL_ORDER)):
        if field in meta and meta[field] != want:
            raise PolicyFormatError(
                f"{source}: metadata field {field!r} is {meta[field]!r}, this driver expects {want!r}"
            )
    return meta
