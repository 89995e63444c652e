"""Load a policy file; the runtime follows from the file: ``.pt`` TorchScript, ``.npz`` numpy.

Both loaders return an object with ``metadata`` (dict, checked by
:func:`deploy.spec.check_metadata`), ``runtime`` (``"torch"``/``"numpy"``) and
``predict(frames)``: uint8 ``(batch, 45, 80, 3)`` BGR -> float ``(batch, 3)`` probabilities.
torch is imported only when a ``.pt`` file is loaded.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from deploy.spec import PolicyFormatError, check_metadata


class Policy(Protocol):
    metadata: dict
    runtime: str

    def predict(self, frames: np.ndarray) -> np.ndarray: ...


def frozen_copy(module: Any) -> Any:
    """A frozen copy (``torch.jit.freeze``) of a scripted policy for the per-frame calls: its
    parameters, buffers and attributes become constants of ``forward`` and
    ``probs_and_evidence`` (kept when present), which saves the interpreter's attribute and list
    look-ups (about 5 % of a single frame of the default policy, docs/benchmarks.md). Numerics
    are untouched (``optimize_numerics=False``). A module that cannot be frozen (e.g. an
    archive from an older torch) is returned as it is, with a RuntimeWarning that says why (the
    calls are then a few per cent slower, never different)."""
    import warnings

    import torch

    preserved = [name for name in ("probs_and_evidence",) if hasattr(module, name)]
    try:
        with warnings.catch_warnings():  # torch 2.x marks TorchScript freezing deprecated; it still works
            warnings.simplefilter("ignore", DeprecationWarning)
            return torch.jit.freeze(module, preserved_attrs=preserved, optimize_numerics=False)
    except (RuntimeError, AttributeError, TypeError) as err:
        first_line = (str(err).strip().splitlines() or [type(err).__name__])[0]
        warnings.warn(f"policy not frozen, running the scripted module as loaded: {first_line}", RuntimeWarning,
                      stacklevel=2)
        return module


class TorchPolicy:
    """A TorchScript ``policy.pt``; ``predict`` runs it under ``torch.inference_mode``.

    ``module`` is the loaded script module (metadata, every exported method); the per-frame
    calls (``predict``, ``predict_with_evidence``) run :func:`frozen_copy` of it (``frozen=False``:
    the module itself).
    """

    runtime = "torch"

    def __init__(self, module: Any, metadata: dict, threads: int | None = None, frozen: bool = True) -> None:
        import torch

        self._torch = torch
        self.module = module
        self.metadata = metadata
        self.has_evidence = hasattr(module, "probs_and_evidence")  # SPN policies give log P(frame)
        if threads:
            torch.set_num_threads(threads)
        self._run = frozen_copy(module) if frozen else module

    def predict(self, frames: np.ndarray) -> np.ndarray:
        """``(batch, 45, 80, 3)`` uint8 -> ``(batch, 3)`` float32 probabilities."""
        torch = self._torch
        with torch.inference_mode():
            out = self._run(torch.from_numpy(np.ascontiguousarray(frames, dtype=np.uint8)))
        return out.detach().cpu().numpy()

    def predict_with_evidence(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Probabilities and, for SPN policies, log P(frame) ``(batch,)`` from one pass (else None)."""
        if not self.has_evidence:
            return self.predict(frames), None
        torch = self._torch
        with torch.inference_mode():
            probs, log_px = self._run.probs_and_evidence(torch.from_numpy(np.ascontiguousarray(frames, dtype=np.uint8)))
        return probs.cpu().numpy(), log_px.cpu().numpy()


def load_torchscript(path: Path, threads: int | None = None) -> TorchPolicy:
    """``torch.jit.load`` with the ``metadata.json`` extra file; checks the metadata."""
    try:
        import torch
    except ImportError as exc:
        raise PolicyFormatError(
            f"{path}: loading a .pt policy needs torch ({exc}); on a Pi without torch use the policy.npz runtime"
        ) from None
    extra = {"metadata.json": ""}
    try:
        module = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
    except Exception as exc:  # torch raises RuntimeError/ValueError variants for bad archives
        raise PolicyFormatError(f"{path}: not a loadable TorchScript archive ({exc})") from None
    module.eval()
    texts = {}
    if extra["metadata.json"]:
        raw = extra["metadata.json"]
        texts["extra file metadata.json"] = raw.decode() if isinstance(raw, bytes) else raw
    if hasattr(module, "metadata"):
        texts["attribute metadata"] = str(module.metadata)
    if not texts:
        raise PolicyFormatError(f"{path}: no metadata (neither extra file metadata.json nor attribute 'metadata')")
    parsed = {where: check_metadata(text, f"{path} ({where})") for where, text in texts.items()}
    metas = list(parsed.values())
    if len(metas) == 2 and metas[0] != metas[1]:
        raise PolicyFormatError(f"{path}: extra file metadata.json and attribute 'metadata' disagree")
    return TorchPolicy(module, metas[0], threads)


def load_policy(path: str | Path, threads: int | None = None) -> Policy:
    """Load ``path`` with the runtime its suffix names (``.pt``/``.ts`` torch, ``.npz`` numpy)."""
    path = Path(path)
    if not path.is_file():
        raise PolicyFormatError(f"{path}: policy file not found")
    suffix = path.suffix.lower()
    if suffix not in (".pt", ".ts", ".pth", ".npz"):
        raise PolicyFormatError(f"{path}: unknown policy suffix {suffix!r}; expected .pt (TorchScript) or .npz (numpy)")
    try:
        if suffix == ".npz":
            from deploy.numpy_runtime import load_npz

            return load_npz(path)
        return load_torchscript(path, threads)
    except PolicyFormatError:
        raise
    except Exception as exc:  # noqa: BLE001 - a corrupt file (truncated zip, bad CRC, odd arrays) is a bad policy
        raise PolicyFormatError(f"{path}: corrupt or inconsistent policy file ({type(exc).__name__}: {exc})") from None


def describe(policy: Policy) -> str:
    """One line naming the runtime and the model for logs."""
    m = policy.metadata
    return json.dumps({"runtime": policy.runtime, "model": m.get("model"), "preprocess": m.get("preprocess")})
