"""TensorBoard tags, History.to_dict and the progress bar."""

from __future__ import annotations

import json

import torch
from torch.utils.tensorboard import SummaryWriter

from spn_torch import compile_spn
from spn_torch.learning import WeightLearningConfig, train_weights
from spn_torch.learning.monitor import network_size
from spn_factory import correlated_problem


def test_tensorboard_tags_and_history(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    graph, x = correlated_problem(200, seed=2)
    spn = compile_spn(graph, torch.float64)
    writer = SummaryWriter(str(tmp_path))
    cfg = WeightLearningConfig(method="d", lr=3e-3, epochs=2, batch_size=50, validation_fraction=0.25)
    spn, hist = train_weights(spn, x, 0, 2, cfg, writer=writer, progress=True)
    writer.close()
    acc = EventAccumulator(str(tmp_path), size_guidance={"histograms": 0, "scalars": 0})
    acc.Reload()
    scalars = set(acc.Tags()["scalars"])
    for tag in ("train/ll", "train/cll", "train/acc", "val/ll", "val/cll", "val/acc", "opt/lr",
                "time/epoch_seconds", "step/objective", "network/edges", "network/sum_nodes"):
        assert tag in scalars, tag
    assert "weights/all" in acc.Tags()["histograms"]
    assert len(acc.Scalars("train/acc")) == 3
    d = hist.to_dict()
    json.dumps(d)
    assert set(d) >= {"epoch", "train_ll", "train_cll", "train_acc", "val_ll", "val_cll", "val_acc", "seconds", "lr"}
    assert all(len(d[k]) == 3 for k in ("epoch", "seconds", "val_acc"))
    assert network_size(spn)["sum_edges"] == sum(int(m.mask.sum()) for m in spn.sum_layers())
