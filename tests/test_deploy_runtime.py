"""Both runtimes: numpy policy.npz == TorchScript policy.pt to 1e-5; metadata checks refuse bad files."""

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_deploy_support import SHARED, policy_metadata, write_policies  # noqa: E402

from deploy.runtime import load_policy  # noqa: E402
from deploy.spec import PolicyFormatError  # noqa: E402


@pytest.fixture(scope="module")
def policies(tmp_path_factory) -> tuple[Path, Path]:
    return write_policies(tmp_path_factory.mktemp("policy"), "q4")


def frames() -> np.ndarray:
    rng = np.random.default_rng(3)
    out = [rng.integers(0, 256, (5, 45, 80, 3), dtype=np.uint8)]
    folder = SHARED / "data" / "robot_frames"
    if folder.is_dir():
        out.append(np.stack([cv2.imread(str(p)) for p in sorted(folder.glob("*.png"))]))
    return np.concatenate(out)


def test_numpy_matches_torchscript(policies) -> None:
    pt, npz = policies
    a, b = load_policy(pt), load_policy(npz)
    assert (a.runtime, b.runtime) == ("torch", "numpy")
    assert a.metadata == b.metadata
    x = frames()
    pa, pb = a.predict(x), b.predict(x)
    assert pa.shape == pb.shape == (len(x), 3)
    np.testing.assert_allclose(pb.sum(1), 1.0, atol=1e-9)
    np.testing.assert_allclose(pb, pa, atol=1e-5)


@pytest.mark.parametrize("method", ["binarize", "q2_eq", "none"])
def test_parity_other_preprocessing(tmp_path: Path, method: str) -> None:
    pt, npz = write_policies(tmp_path, method, seed=1)
    x = frames()
    np.testing.assert_allclose(load_policy(npz).predict(x), load_policy(pt).predict(x), atol=1e-5)


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("schema", "spn_torch.policy/2", "'schema' is 'spn_torch.policy/2'"),
        ("actions", ["UP", "RIGHT", "LEFT"], "'actions'"),
        ("input_shape", [90, 160, 3], "'input_shape'"),
        ("channel_order", "RGB", "'channel_order'"),
    ],
)
def test_refuses_mismatched_metadata(tmp_path: Path, field: str, value, match: str) -> None:
    meta = policy_metadata("q2", **{field: value})
    pt, npz = write_policies(tmp_path, "q2", meta=meta)
    for path in (pt, npz):
        with pytest.raises(PolicyFormatError, match=match) as info:
            load_policy(path)
        assert str(path) in str(info.value)


def test_refuses_missing_metadata_and_bad_files(tmp_path: Path, policies) -> None:
    module = torch.jit.script(torch.nn.Identity())
    bare = tmp_path / "bare.pt"
    torch.jit.save(module, str(bare))
    with pytest.raises(PolicyFormatError, match="no metadata"):
        load_policy(bare)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a zip")
    with pytest.raises(PolicyFormatError, match="not a loadable TorchScript"):
        load_policy(junk)
    with pytest.raises(PolicyFormatError, match="unknown policy suffix"):
        load_policy(Path(__file__))
    with pytest.raises(PolicyFormatError, match="not found"):
        load_policy(tmp_path / "missing.npz")
    data = dict(np.load(policies[1]))
    del data["layer0_kind"]
    np.savez(tmp_path / "cut.npz", **data)
    with pytest.raises(PolicyFormatError, match="missing array 'layer0_kind'"):
        load_policy(tmp_path / "cut.npz")
    data = dict(np.load(policies[1]))
    data["policy_metadata"] = np.array(json.dumps({"schema": "other"}))
    np.savez(tmp_path / "meta.npz", **data)
    with pytest.raises(PolicyFormatError, match="meta.npz"):
        load_policy(tmp_path / "meta.npz")


def test_parity_with_the_real_exporter(tmp_path: Path) -> None:
    policy_mod = pytest.importorskip("spn_torch.lane.policy")
    if not hasattr(policy_mod, "export_policy"):
        pytest.skip("spn_torch.lane.policy.export_policy not there yet")
    from spn_torch.compile import compile_spn
    from spn_torch.lane.preprocess import Preprocess
    from test_deploy_support import random_lane_spn

    pre = Preprocess("q4")
    spn = compile_spn(random_lane_spn(5), torch.float64)
    policy = policy_mod.SPNPolicy(pre, spn, policy_mod.policy_metadata(pre, "spn"))
    pt, npz = policy_mod.export_policy(policy, tmp_path / "policy.pt")
    a, b = load_policy(pt), load_policy(npz)
    assert a.metadata == b.metadata
    x = frames()
    np.testing.assert_allclose(b.predict(x), a.predict(x), atol=1e-5)


def test_torch_runtime_runs_a_frozen_copy(tmp_path: Path) -> None:
    """load_policy freezes the default (tensorized, binarize) policy for its per-frame calls: the
    same probabilities and evidence as the scripted module, one frame and a batch, while
    ``module`` keeps the metadata attribute and every exported method."""
    from deploy.runtime import TorchPolicy
    from spn_torch.lane.policy import TensorizedPolicy, export_policy
    from spn_torch.lane.policy import policy_metadata as lane_metadata
    from spn_torch.lane.preprocess import Preprocess
    from spn_torch.tensorized.build import build_convspn
    from spn_torch.tensorized.config import ConvSPNConfig

    pre = Preprocess("binarize")
    cfg = ConvSPNConfig(components=3, channels=(4, 4), patches=((2, 2), (2, 2), (12, 20)), shared_stages=1, init_noise=1.0)
    spn = build_convspn(cfg, 45, 80, 2, 3, seed=4)
    pt, _ = export_policy(TensorizedPolicy(pre, spn, lane_metadata(pre, "spn", {})), tmp_path / "policy.pt", write_arrays=False)
    frozen = load_policy(pt)
    plain = TorchPolicy(frozen.module, frozen.metadata, frozen=False)
    assert frozen._run is not frozen.module and plain._run is plain.module
    assert hasattr(frozen.module, "metadata") and hasattr(frozen.module, "log_evidence") and frozen.has_evidence
    x = frames()
    for batch in (x[:1], x[5:6], x):
        np.testing.assert_array_equal(frozen.predict(batch), plain.predict(batch))
        (p1, e1), (p2, e2) = frozen.predict_with_evidence(batch), plain.predict_with_evidence(batch)
        np.testing.assert_array_equal(p1, p2)
        np.testing.assert_array_equal(e1, e2)


def test_frozen_copy_warns_when_it_cannot_freeze() -> None:
    """A module torch cannot freeze is run as it is, and the caller is told why (not silently)."""
    import torch

    from deploy.runtime import frozen_copy

    module = torch.nn.Linear(2, 2)  # not a ScriptModule: torch.jit.freeze refuses it
    with pytest.warns(RuntimeWarning, match="policy not frozen"):
        assert frozen_copy(module) is module
