"""Validation errors name the node at fault; JSON round trips keep the network."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from spn_factory import all_assignments, random_spn
from spn_torch import Categorical, Gaussian, Graph, Indicator, InvalidSPNError, Product, Sum, compile_spn


def test_incomplete_sum_is_named() -> None:
    bad = Sum([Categorical(0, [0.5, 0.5]), Categorical(1, [0.5, 0.5])], [0.5, 0.5], name="mix")
    with pytest.raises(InvalidSPNError, match=r"sum node #2 'mix' is not complete"):
        Graph(bad).validate()


def test_non_decomposable_product_is_named() -> None:
    a = Categorical(0, [0.5, 0.5])
    bad = Product([a, Categorical(0, [0.2, 0.8])], name="p")
    with pytest.raises(InvalidSPNError, match=r"product node #2 'p' is not decomposable.*\{0\}"):
        Graph(bad).validate()


@pytest.mark.parametrize(
    "weights, message",
    [([0.5, -0.1], "negative weight"), ([np.nan, 1.0], "non-finite"), ([0.0, 0.0], "all zero"), ([1.0], "weights of shape")],
)
def test_bad_weights_are_named(weights, message) -> None:
    node = Sum([Categorical(0, [0.5, 0.5]), Categorical(0, [0.1, 0.9])], weights, name="w")
    with pytest.raises(InvalidSPNError, match=f"sum node #2 'w'.*{message}"):
        Graph(node).validate()


@pytest.mark.parametrize(
    "leaf, message",
    [
        (Categorical(0, [0.5, 0.6]), "summing to"),
        (Categorical(0, [1.5, -0.5]), "invalid probabilities"),
        (Gaussian(0, 0.0, 0.0), "invalid mean/std"),
        (Indicator(0, 3, 2), "outside"),
    ],
)
def test_bad_leaves_are_named(leaf, message) -> None:
    leaf.name = "bad"
    with pytest.raises(InvalidSPNError, match=f"node #0 'bad'.*{message}"):
        Graph(Product([leaf, Categorical(1, [1.0])])).validate()


def test_unnormalized_sum_rejected_only_when_required() -> None:
    node = Sum([Categorical(0, [0.5, 0.5]), Categorical(0, [0.1, 0.9])], [2.0, 1.0])
    graph = Graph(node)
    graph.validate()
    with pytest.raises(InvalidSPNError, match="summing to 3"):
        graph.validate(require_normalized=True)
    graph.normalize().validate(require_normalized=True)
    np.testing.assert_allclose(node.weights, [2 / 3, 1 / 3])


def test_cycle_is_rejected() -> None:
    p = Product([Categorical(0, [1.0])])
    s = Sum([p], [1.0])
    p.children.append(s)
    with pytest.raises(InvalidSPNError, match="cycle"):
        Graph(s)


def test_json_round_trip_keeps_values(tmp_path) -> None:
    rng = np.random.default_rng(4)
    cats = [2, 3, 2, 2]
    graph = random_spn(cats, rng, depth=3, sum_children=(2, 3), share=True, leaf_mixtures=False)
    path = tmp_path / "g.json"
    graph.save(path)
    again = Graph.load(path)
    assert again.stats() == graph.stats()
    xs = torch.from_numpy(all_assignments(cats))
    a = compile_spn(graph, torch.float64)(xs).detach()
    b = compile_spn(again, torch.float64)(xs).detach()
    torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_json_errors_name_file_and_field(tmp_path) -> None:
    path = tmp_path / "g.json"
    path.write_text("{not json")
    with pytest.raises(InvalidSPNError, match="g.json: not valid JSON"):
        Graph.load(path)
    path.write_text(json.dumps({"schema": "spn_torch.graph", "version": 99, "nodes": []}))
    with pytest.raises(InvalidSPNError, match="field 'version'"):
        Graph.load(path)
    good = Graph(Product([Categorical(0, [0.5, 0.5]), Categorical(1, [0.5, 0.5])])).to_dict()
    del good["nodes"][0]["probs"]
    path.write_text(json.dumps(good))
    with pytest.raises(InvalidSPNError, match="node record 0 lacks field 'probs'"):
        Graph.load(path)
    with pytest.raises(InvalidSPNError, match="no such file"):
        Graph.load(tmp_path / "missing.json")


def test_stats_counts_nodes_and_edges() -> None:
    shared = Categorical(1, [0.5, 0.5])
    root = Sum([Product([Categorical(0, [1.0, 0.0]), shared]), Product([Categorical(0, [0.0, 1.0]), shared])], [0.5, 0.5])
    st = Graph(root).stats()
    assert (st.nodes, st.edges, st.sums, st.products, st.leaves, st.depth) == (6, 6, 1, 2, 3, 2)
