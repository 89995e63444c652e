"""deploy/ imports only stdlib, numpy, cv2, nxt, tornado (web view), lazily torch; numpy runtime runs without torch."""

import ast
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ALLOWED_THIRD_PARTY = {"numpy", "cv2", "nxt", "torch", "tornado", "deploy"}  # tornado: deploy/web*.py
FORBIDDEN = {"spn_torch", "hydra", "omegaconf", "sklearn", "tensorboard", "scipy", "torch"}


def imports(path: Path) -> list[tuple[str, int, bool]]:
    """``(top-level module, line, at module level)`` of every import in ``path``."""
    tree = ast.parse(path.read_text(), str(path))
    top = {id(n) for n in tree.body}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name.split(".")[0], node.lineno, id(node) in top) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            out.append((node.module.split(".")[0], node.lineno, id(node) in top))
    return out


def test_deploy_imports_only_allowed_modules() -> None:
    files = sorted((REPO / "deploy").glob("*.py"))
    assert files
    for path in files:
        for name, line, module_level in imports(path):
            where = f"{path.relative_to(REPO)}:{line} imports {name}"
            assert name in sys.stdlib_module_names or name in ALLOWED_THIRD_PARTY, where
            assert name not in FORBIDDEN - {"torch"}, where
            assert not (name == "torch" and module_level), where + " at module level (must be lazy)"


BLOCKER = r"""
import sys, importlib.abc
BLOCKED = {"torch", "spn_torch", "hydra", "omegaconf", "sklearn", "tensorboard", "scipy"}
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"blocked import of {name}")
        return None
sys.meta_path.insert(0, Block())
"""


def test_numpy_runtime_and_driver_without_torch(tmp_path: Path) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_deploy_support import write_policies

    pt, npz = write_policies(tmp_path, "q3")
    frames = tmp_path / "frames"
    frames.mkdir()
    import cv2
    import numpy as np

    for i in range(3):
        cv2.imwrite(str(frames / f"{i}.png"), np.full((90, 160, 3), 60 * i, np.uint8))
    script = BLOCKER + f"""
import numpy as np
from deploy.runtime import load_policy
from deploy.spec import PolicyFormatError
p = load_policy({str(npz)!r})
probs = p.predict(np.zeros((2, 45, 80, 3), np.uint8))
assert probs.shape == (2, 3) and abs(probs.sum() - 2) < 1e-9
try:
    load_policy({str(pt)!r})
except PolicyFormatError as e:
    assert "needs torch" in str(e), e
else:
    raise SystemExit("loading .pt without torch should fail clearly")
from deploy import drive
code = drive.main(["--policy", {str(npz)!r}, "--camera", {str(frames)!r}, "--dry-run", "--log", "",
                   "--window", "off", "--keys", "none"])
import deploy.record, deploy.convert, deploy.catalog, deploy.overlay, deploy.brick, deploy.fake_nxt
assert not any(m.split(".")[0] in ("torch", "spn_torch") for m in sys.modules)
raise SystemExit(code)
"""
    res = subprocess.run([sys.executable, "-c", script], cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)),
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
