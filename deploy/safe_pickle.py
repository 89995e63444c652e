"""The one loader for label pickles (the original robot project's ``<session>_pickle`` files).

A pickle can name any importable callable and have it called while loading (``__reduce__``),
so a recording from elsewhere could run code. :func:`load_label_pickle` uses an unpickler
whose ``find_class`` refuses every global: plain containers, strings and numbers (which
pickle encodes with their own opcodes) load, nothing else does. Both the robot's replay
source (:mod:`deploy.camera`) and training's recording loader (``spn_torch.lane.data``) call it.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path


class RefusedPickle(ValueError):
    """A label pickle that is unreadable, refers to objects/code, or does not hold a dict."""


class _NoGlobals(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        raise pickle.UnpicklingError(f"it refers to {module}.{name} (only plain dicts, strings and numbers are allowed)")


def load_label_pickle(path: str | Path) -> dict:
    """The dict stored in the label pickle ``path``; :class:`RefusedPickle` names the file otherwise."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise RefusedPickle(f"{path}: cannot read label pickle ({exc.strerror or exc})") from None
    try:
        data = _NoGlobals(io.BytesIO(raw)).load()
    except pickle.UnpicklingError as exc:
        raise RefusedPickle(f"{path}: label pickle refused: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - a corrupt stream raises many kinds (EOFError, ValueError, ...)
        raise RefusedPickle(f"{path}: not a readable label pickle ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, dict):
        raise RefusedPickle(f"{path}: label pickle must hold a dict, got {type(data).__name__}")
    return data
