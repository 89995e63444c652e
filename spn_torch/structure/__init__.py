"""Structure learning: LearnSPN (Gens & Domingos 2013), the clustering architecture (Dennis &
Ventura 2012) and the convolutional tensorized SPN (``convspn``).

Every learner returns a :class:`LearnResult`: a :class:`spn_torch.graph.Graph` to compile, or
(``convspn``) a ready network of dense layers in ``LearnResult.network``.
:func:`learn_structure` picks a learner by name from :data:`LEARNERS` and :data:`CONFIGS`
names its options class; :func:`register_learner` adds one.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import numpy as np

from spn_torch.structure.clusterarch import ClusterArchConfig, learn_cluster_architecture
from spn_torch.structure.convspn import learn_convspn
from spn_torch.structure.learnspn import LearnResult, LearnSPNConfig, learn_spn
from spn_torch.structure.validation import StructureInputError, check_labels
from spn_torch.tensorized import ConvSPNConfig

Learner = Callable[..., LearnResult]


def _learnspn(clustering: str) -> Learner:
    def run(data: np.ndarray, *, num_categories: Sequence[int] | np.ndarray | None = None,
            labels: np.ndarray | None = None, num_classes: int | None = None,
            config: LearnSPNConfig | None = None, seed: int = 0, progress: bool = False,
            image_shape: tuple[int, int] | None = None) -> LearnResult:
        cfg = dataclasses.replace(config or LearnSPNConfig(), clustering=clustering)
        class_var = None
        if labels is not None:  # the class becomes one more (last) variable of the joint
            if num_classes is None:
                raise StructureInputError("num_classes is required when labels are given")
            x = np.asarray(data)
            y = check_labels(labels, x.shape[0], num_classes)
            k = None if num_categories is None else np.append(np.asarray(num_categories), num_classes)
            data = np.concatenate([x, y[:, None].astype(x.dtype)], 1)
            num_categories = k
            class_var = x.shape[1]
        return learn_spn(data, num_categories, cfg, seed=seed, progress=progress, class_var=class_var)

    return run


def _clusterarch(data: np.ndarray, *, num_categories: Sequence[int] | np.ndarray | None = None,
                 labels: np.ndarray | None = None, num_classes: int | None = None,
                 config: ClusterArchConfig | None = None, seed: int = 0, progress: bool = False,
                 image_shape: tuple[int, int] | None = None) -> LearnResult:
    return learn_cluster_architecture(data, labels, num_classes, config, seed=seed, progress=progress)


LEARNERS: dict[str, Learner] = {
    "learnspn": _learnspn("kmeans"),
    "learnspn_dbscan": _learnspn("dbscan"),
    "clusterarch": _clusterarch,
    "convspn": learn_convspn,
}

CONFIGS: dict[str, type] = {
    "learnspn": LearnSPNConfig,
    "learnspn_dbscan": LearnSPNConfig,
    "clusterarch": ClusterArchConfig,
    "convspn": ConvSPNConfig,
}


def register_learner(name: str, learner: Learner, config_class: type | None = None) -> None:
    """Make ``learner`` available to :func:`learn_structure` as ``name`` (same keyword signature),
    with ``config_class`` the frozen dataclass of its options (for config files)."""
    LEARNERS[name] = learner
    if config_class is not None:
        CONFIGS[name] = config_class


def learn_structure(name: str, data: np.ndarray, **kwargs) -> LearnResult:
    """Learn a structure with the learner registered as ``name``.

    Keyword arguments: ``num_categories``, ``labels``, ``num_classes``, ``config``, ``seed``,
    ``progress``, ``image_shape`` (``(height, width)`` when the columns are pixels; ``convspn``
    needs it). With ``labels`` every learner returns the joint model over the data columns plus
    the class as the last variable.
    """
    if name not in LEARNERS:
        raise KeyError(f"unknown structure learner {name!r}; known: {sorted(LEARNERS)}")
    return LEARNERS[name](data, **kwargs)


__all__ = [
    "CONFIGS", "ClusterArchConfig", "ConvSPNConfig", "LEARNERS", "LearnResult", "learn_convspn", "LearnSPNConfig", "StructureInputError",
    "learn_cluster_architecture", "learn_spn", "learn_structure", "register_learner",
]
