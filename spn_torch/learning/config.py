"""Options of sum-weight learning: :class:`WeightLearningConfig` and the method names.

Method letters follow the paper's Table 1 where it has them ("g", "d", "s"); the hard variants
are "hg" and "hd", hard EM is "em". :func:`parse_method` maps the long aliases used in Hydra
configs ("gen_soft", "disc_hard", "proportional", ...) to these letters.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

from spn_torch.field_checks import is_finite_number, is_int

METHODS: dict[str, str] = {
    "g": "generative soft gradient descent",
    "d": "discriminative soft gradient descent",
    "hg": "generative hard gradient descent",
    "hd": "discriminative hard gradient descent",
    "em": "hard EM",
    "s": "no optimization (keep the initial weights)",
}

ALIASES: dict[str, str] = {
    "gen_soft": "g", "generative": "g", "soft_gen": "g", "generative_soft": "g",
    "disc_soft": "d", "discriminative": "d", "soft_disc": "d", "discriminative_soft": "d",
    "gen_hard": "hg", "hard_gen": "hg", "generative_hard": "hg",
    "disc_hard": "hd", "hard_disc": "hd", "discriminative_hard": "hd",
    "hard_em": "em", "viterbi_em": "em",
    "none": "s", "proportional": "s", "random": "s", "no_opt": "s",
}

OPTIMIZERS = ("sgd", "adam")
SOFT_METHODS = ("g", "d")
HARD_METHODS = ("hg", "hd")
DISCRIMINATIVE_METHODS = ("d", "hd")
EM_OBJECTIVES = ("joint", "conditional", "conditional_soft")
CLASS_SCORES = ("sum", "max")
RESTART_SELECT = ("val_acc", "val_cll", "sel_acc", "sel_cll")
RESTART_STRIDE = 1000  # restart k seeds its structure and weights with seed + RESTART_STRIDE * k


def parse_method(name: str) -> str:
    """The method letter of ``name`` (a letter or an alias, case-insensitive).

    Raises:
        ValueError: naming the unknown method and listing the accepted names.
    """
    if not isinstance(name, str):
        raise ValueError(f"field 'method' must be a string, got {type(name).__name__}")
    key = name.strip().lower().replace("-", "_")
    if key in METHODS:
        return key
    if key in ALIASES:
        return ALIASES[key]
    raise ValueError(
        f"field 'method' = {name!r} is unknown; use one of {sorted(METHODS)} or an alias {sorted(ALIASES)}"
    )


@dataclass(frozen=True)
class WeightLearningConfig:
    """How :func:`spn_torch.learning.train_weights` learns the sum weights.

    Attributes:
        method: "g", "d", "hg", "hd", "em" or "s" (aliases accepted, stored as the letter).
        lr: learning rate eta of the gradient methods (and of Adam).
        epochs: maximum passes over the training data.
        batch_size: rows per mini-batch (when ``x`` is a tensor).
        l2: lambda of the L2 penalty; each update also does w -= lr * 2 * lambda * w.
        renormalize: make every sum node's weights sum to one after each update.
        smoothing: pseudo-count added to every edge count in hard EM.
        em_step: hard EM's step size eta (tensorized networks): 1 replaces every distribution by
            its normalized counts + smoothing once per epoch (batch EM); eta < 1 is stepwise EM,
            after every mini-batch p <- (1 - eta) p + eta (batch counts + smoothing, normalized).
        em_objective: what hard EM (tensorized networks) ascends: "joint" (log M(x, y), the MPE
            counts with the label observed) or "conditional" (discriminative hard EM: extended
            Baum-Welch updates from the counts with the label observed minus those with the
            label unobserved, after every mini-batch, :mod:`spn_torch.learning.ebw`; early
            stopping then follows the validation CLL) or "conditional_soft" (the same with
            denominator counts of every class's MPE tree weighted by the max-product posterior).
        em_ebw: the EBW constant E of ``em_objective="conditional"`` (> 0; larger: smaller steps).
        em_warmup: epochs of joint hard EM before the conditional updates start (0: none); these
            are batch EM (one M-step per epoch), ``em_step`` damps the conditional updates only.
        em_class_scores: the class scores an ``em``-trained tensorized network classifies with:
            "sum" (log P(x, y)) or "max" (the max-product values, as ``hd``/``hg``).
        min_weight: floor every weight is clamped to before renormalizing (keeps w > 0).
        tol: stop when the training objective changes by less than this between epochs (0: never).
        patience: stop after this many epochs without a better validation objective and restore
            the best weights (0: no early stopping).
        validation_fraction: share of the training rows held out for validation when no
            ``x_val`` is given (0: none).
        learn_leaves: soft methods also learn the categorical leaf tables (entries above log 0
            of non-indicator leaves) and the Gaussian means / log standard deviations.
        optimizer: "sgd" (the paper's plain update, in w-space) or "adam" (gradient methods; on
            the log-weights; for compiled networks the soft methods only, tensorized networks
            also "hg"/"hd" on their logits).
        seed: seed of the shuffling and of the validation split.
        reduce: with fixed leaves, train the small network above the sum-free blocks over block
            values computed once (exact, see :mod:`spn_torch.learning.reduce`); False runs
            every update on the full network.
        hybrid: weight lambda of a generative term in the discriminative objective of tensorized
            networks: ``log P(y | x) + lambda * log P(x, y) / num_vars`` (0: purely discriminative).
        monitor_rows: the per-epoch training metrics (history, TensorBoard, progress bar) are
            measured on the first ``monitor_rows`` training rows (0: all rows); validation
            uses every validation row unless ``val_rows`` is set.
        max_seconds: wall-clock budget of the whole call (setup, updates and per-epoch
            evaluations; 0: none). Checked before every mini-batch, keeping back the time the
            last per-epoch evaluation took: when it runs out the current epoch ends early, is
            measured and training stops with ``History.stopped == "time_budget"``; with
            validation rows the network ends with the best validation objective's parameters.
        epoch_rows: training rows per epoch (0: all). Each epoch takes the next ``epoch_rows``
            rows of a running shuffled order (reshuffled when used up), so large data sets get
            shorter epochs, evaluated (and early-stopped) more often, and every row is used.
        val_rows: per-epoch validation metrics (model selection, early stopping) on a fixed
            random subset of this many validation rows drawn with ``seed`` (0: all rows).
        restarts: independent learning runs on the same rows by a caller that can rebuild the
            network (the lane pipeline: structure and weights again, from init seeds
            ``seed + RESTART_STRIDE * k``); the one with the best ``restart_select`` score is
            kept. 1: one run from ``seed``. :func:`train_weights` itself runs once.
        first_restart: the index ``k`` of the first restart (0: the first one seeds as a single
            run does); with ``restarts=1`` it trains restart ``k`` alone.
        restart_select: the score that picks the restart: "val_acc" (validation accuracy of its
            best epoch, ties broken by the validation CLL), "val_cll" (the reverse), or "sel_acc"
            / "sel_cll" (the same on a separate selection set of rows the caller holds out,
            e.g. the lane pipeline's calibration frames of held-out worlds).
    """

    method: str = "g"
    lr: float = 0.01
    epochs: int = 10
    batch_size: int = 64
    l2: float = 0.0
    renormalize: bool = True
    smoothing: float = 1.0
    em_step: float = 1.0
    em_objective: str = "joint"
    em_ebw: float = 2.0
    em_warmup: int = 0
    em_class_scores: str = "sum"
    min_weight: float = 1e-6
    tol: float = 0.0
    patience: int = 0
    validation_fraction: float = 0.0
    learn_leaves: bool = False
    optimizer: str = "sgd"
    seed: int = 0
    reduce: bool = True
    hybrid: float = 0.0
    monitor_rows: int = 0
    max_seconds: float = 0.0
    epoch_rows: int = 0
    val_rows: int = 0
    restarts: int = 1
    first_restart: int = 0
    restart_select: str = "val_acc"

    def __post_init__(self) -> None:
        object.__setattr__(self, "method", parse_method(self.method))
        opt = str(self.optimizer).lower()
        object.__setattr__(self, "optimizer", opt)
        _check(opt in OPTIMIZERS, "optimizer", self.optimizer, f"one of {OPTIMIZERS}")
        _check(opt == "sgd" or self.method in SOFT_METHODS + HARD_METHODS, "optimizer", self.optimizer,
               f"'sgd' for method {self.method!r} (adam is for the gradient methods 'g', 'd', 'hg', 'hd')")
        _check(is_finite_number(self.lr) and self.lr > 0, "lr", self.lr, "a finite number > 0")
        _check(is_int(self.epochs) and self.epochs >= 0, "epochs", self.epochs, "an integer >= 0")
        _check(is_int(self.batch_size) and self.batch_size >= 1, "batch_size", self.batch_size, "an integer >= 1")
        _check(is_finite_number(self.l2) and self.l2 >= 0, "l2", self.l2, "a finite number >= 0")
        _check(is_finite_number(self.smoothing) and self.smoothing >= 0, "smoothing", self.smoothing, "a finite number >= 0")
        _check(is_finite_number(self.em_step) and 0 < self.em_step <= 1, "em_step", self.em_step, "in (0, 1]")
        _check(self.em_objective in EM_OBJECTIVES, "em_objective", self.em_objective, f"one of {EM_OBJECTIVES}")
        _check(is_finite_number(self.em_ebw) and self.em_ebw > 0, "em_ebw", self.em_ebw, "a finite number > 0")
        _check(is_int(self.em_warmup) and self.em_warmup >= 0, "em_warmup", self.em_warmup, "an integer >= 0")
        _check(self.em_class_scores in CLASS_SCORES, "em_class_scores", self.em_class_scores, f"one of {CLASS_SCORES}")
        _check(self.method == "em" or (self.em_objective == "joint" and self.em_warmup == 0 and self.em_class_scores == "sum"),
               "em_objective", self.em_objective, f"'joint' (with em_warmup 0, em_class_scores 'sum') for method {self.method!r}: "
               "the em_* fields belong to method 'em'")
        _check(is_finite_number(self.min_weight) and 0 < self.min_weight < 1, "min_weight", self.min_weight, "in (0, 1)")
        _check(is_finite_number(self.tol) and self.tol >= 0, "tol", self.tol, "a finite number >= 0")
        _check(is_int(self.patience) and self.patience >= 0, "patience", self.patience, "an integer >= 0")
        _check(is_finite_number(self.validation_fraction) and 0 <= self.validation_fraction < 1,
               "validation_fraction", self.validation_fraction, "in [0, 1)")
        _check(isinstance(self.renormalize, bool), "renormalize", self.renormalize, "a bool")
        _check(isinstance(self.learn_leaves, bool), "learn_leaves", self.learn_leaves, "a bool")
        _check(isinstance(self.reduce, bool), "reduce", self.reduce, "a bool")
        _check(is_int(self.seed), "seed", self.seed, "an integer")
        _check(is_finite_number(self.hybrid) and self.hybrid >= 0, "hybrid", self.hybrid, "a finite number >= 0")
        _check(is_int(self.monitor_rows) and self.monitor_rows >= 0, "monitor_rows", self.monitor_rows, "an integer >= 0")
        _check(is_finite_number(self.max_seconds) and self.max_seconds >= 0, "max_seconds", self.max_seconds,
               "a finite number of seconds >= 0 (0: no budget)")
        _check(is_int(self.epoch_rows) and self.epoch_rows >= 0, "epoch_rows", self.epoch_rows, "an integer >= 0 (0: all rows)")
        _check(is_int(self.val_rows) and self.val_rows >= 0, "val_rows", self.val_rows, "an integer >= 0 (0: all rows)")
        _check(is_int(self.restarts) and self.restarts >= 1, "restarts", self.restarts, "an integer >= 1")
        _check(is_int(self.first_restart) and self.first_restart >= 0, "first_restart", self.first_restart, "an integer >= 0")
        _check(self.restart_select in RESTART_SELECT, "restart_select", self.restart_select, f"one of {RESTART_SELECT}")

    def restart_seed(self, k: int) -> int:
        """The init seed of restart ``k`` (``seed`` for restart 0)."""
        return int(self.seed) + RESTART_STRIDE * int(k)

    @property
    def discriminative(self) -> bool:
        """True for the methods whose objective is the conditional log-likelihood."""
        return self.method in DISCRIMINATIVE_METHODS or (self.method == "em" and self.em_objective != "joint")

    @classmethod
    def from_dict(cls, data: Any) -> "WeightLearningConfig":
        """Build from a mapping (a plain dict or a Hydra ``DictConfig``); unknown keys are errors."""
        items = dict(data.items()) if hasattr(data, "items") else None
        if items is None:
            raise ValueError(f"weight learning config must be a mapping, got {type(data).__name__}")
        known = set(cls.__dataclass_fields__)
        extra = sorted(set(items) - known)
        if extra:
            raise ValueError(f"unknown weight learning field(s) {extra}; known: {sorted(known)}")
        return cls(**items)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def with_(self, **changes: Any) -> "WeightLearningConfig":
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)


def _check(ok: bool, field: str, value: Any, want: str) -> None:
    if not ok:
        raise ValueError(f"weight learning field {field!r} = {value!r} must be {want}")
