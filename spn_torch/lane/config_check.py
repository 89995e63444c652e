"""Checks a resolved training config before anything runs: unknown keys, wrong types, bad counts.

:func:`check_config` is called once at the start of :func:`spn_torch.lane.pipeline.run`. The
rules come from the config files themselves, so a group that gains a field needs no change
here:

* top level: the keys of ``configs/config.yaml`` (its ``defaults`` name the groups) and the
  keys the ``experiment`` options set globally;
* each group (a folder under ``configs/``): the keys of the chosen option's yaml -- the option
  is the file whose *discriminator* (the key whose value is the file's own name, e.g.
  ``source: npy`` in ``data/npy.yaml``, ``name: spn`` in ``model/spn.yaml``) matches the
  config -- plus the keys documented as optional in :data:`OPTIONAL` (for structure and
  weights the fields of the dataclass that consumes them);
* a value's type must match the option's default (int, float -- an int is fine --, bool,
  str); null defaults and interpolations take anything, :data:`NULLABLE` keys (per group or
  ``group/option``) may be null;
* :data:`MINIMUM` bounds counts; ``model.dtype`` is ``float32`` or ``float64``.

An unknown key is named with its group and the closest known key (``difflib``).
"""

from __future__ import annotations

import difflib
import importlib
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import yaml

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"
TOP = "top level"
#: keys a group option accepts without listing them: a set of names, or "module:Class" whose
#: dataclass fields are accepted ("*" = every option of the group)
OPTIONAL: dict[str, dict[str, Any]] = {
    # a structure option also accepts every field of its learner's options class, looked up by
    # the option's `name` in the learner registry (spn_torch.structure.CONFIGS), see _optional
    "structure": {"*": {"name", "weights", "search"}},
    "weights": {"*": "spn_torch.learning:WeightLearningConfig"},
    "model": {"dfn": "spn_torch.lane.baselines:NetTrainConfig", "cnn": "spn_torch.lane.baselines:NetTrainConfig",
              "*": {"dtype"}},
    "preprocess": {"*": {"legacy_gray"}},
}
NULLABLE = {"data": {"n_valid"}, "data/npy": {"n_train", "n_test"}}  # npy: null = all frames; n_valid: null = none
MINIMUM = {"data": {"n_train": 0, "n_test": 0, "n_valid": 0, "tracks": 1, "test_fraction": 0.0},
           TOP: {"latency_repeats": 1, "threads": 0, "ood_quantile": 0.0}}
DTYPES = ("float32", "float64")


class InvalidConfig(ValueError):
    """A config key or value that the pipeline cannot use; the message names group and key."""


def _load_yaml(path: Path) -> dict:
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict):
        raise InvalidConfig(f"{path}: a config file must hold a mapping, got {type(data).__name__}")
    return data


def _optional(group: str, option: str | None, values: Mapping[str, Any] | None = None) -> set[str]:
    out: set[str] = set()
    if group == "structure" and values is not None:
        from spn_torch.structure import CONFIGS

        cls = CONFIGS.get(str(values.get("name")))
        if cls is not None and is_dataclass(cls):
            out |= {f.name for f in fields(cls)}
    table = OPTIONAL.get(group, {})
    for spec in (table.get("*"), table.get(option) if option else None):
        if isinstance(spec, str):
            module, _, name = spec.partition(":")
            cls = getattr(importlib.import_module(module), name)
            out |= {f.name for f in fields(cls)} if is_dataclass(cls) else set()
        elif spec:
            out |= set(spec)
    return out


def _options(group_dir: Path) -> dict[str, dict]:
    return {p.stem: _load_yaml(p) for p in sorted(group_dir.glob("*.yaml"))}


def _chosen(values: Mapping[str, Any], options: dict[str, dict]) -> str | None:
    """The option whose discriminator key (value == file name) matches ``values``."""
    for stem, defaults in options.items():
        keys = [k for k, v in defaults.items() if v == stem]
        if keys and all(values.get(k) == stem for k in keys):
            return stem
    return None


def _suggest(key: str, allowed: set[str]) -> str:
    close = difflib.get_close_matches(key, sorted(allowed), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _check_keys(group: str, values: Mapping[str, Any], allowed: set[str], where: str, fail) -> None:
    unknown = sorted(set(values) - allowed)
    if unknown:
        hints = "".join(_suggest(k, allowed) for k in unknown[:1])
        raise fail(f"{group}: unknown field(s) {unknown}{hints}; {where} allows {sorted(allowed)}")


def _check_type(group: str, option: str, key: str, value: Any, default: Any, where: str, fail) -> None:
    nullable = key in NULLABLE.get(group, set()) | NULLABLE.get(f"{group}/{option}", set())
    if default is None or value is None and nullable:
        return
    if isinstance(default, str) and ("${" in default or default == "???"):
        return  # interpolated or mandatory: the resolved value's type is the referenced one's
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    elif isinstance(default, str):
        ok = isinstance(value, str)
    else:
        ok = True
    if not ok:
        kind = type(default).__name__ + (" (or null)" if nullable else "")
        raise fail(f"{_name(group, key)} must be {kind} like its default {default!r} in {where}, got {value!r}")


def _name(group: str, key: str) -> str:
    return key if group == TOP else f"{group}.{key}"


def _check_ranges(group: str, values: Mapping[str, Any], fail) -> None:
    for key, low in MINIMUM.get(group, {}).items():
        v = values.get(key)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and v < low:
            raise fail(f"{_name(group, key)} must be >= {low}, got {v!r}")


def check_config(cfg: Mapping[str, Any], error: Callable[[str], Exception] = InvalidConfig,
                 config_dir: str | Path = CONFIG_DIR) -> None:
    """Raise ``error(message)`` for the first problem in the resolved config ``cfg`` (a nested dict).

    Without ``config_dir`` (an installed package without ``configs/``) only the value rules
    that need no yaml are checked (``model.dtype``, counts).
    """
    root = Path(config_dir)
    model = cfg.get("model") if isinstance(cfg.get("model"), Mapping) else {}
    if "dtype" in model and model["dtype"] not in DTYPES:
        raise error(f"model.dtype must be one of {list(DTYPES)}, got {model['dtype']!r}")
    for group in ("data", TOP):
        _check_ranges(group, cfg if group == TOP else cfg.get("data") or {}, error)
    if not (root / "config.yaml").is_file():
        return
    top = _load_yaml(root / "config.yaml")
    groups = {p.name for p in root.iterdir() if p.is_dir()}
    allowed_top = set(top) - {"defaults", "hydra"} | groups
    for options in (_options(root / "experiment") if (root / "experiment").is_dir() else {}).values():
        allowed_top |= set(options) - {"defaults", "hydra"}
    _check_keys(TOP, {k: v for k, v in cfg.items() if k != "hydra"}, allowed_top, f"{root / 'config.yaml'}", error)
    for key, value in cfg.items():
        if key in top and key not in groups:
            _check_type(TOP, "", key, value, top[key], str(root / "config.yaml"), error)
    for group in sorted(groups & set(cfg)):
        values = cfg[group]
        if not isinstance(values, Mapping):
            raise error(f"{group}: must be a group of fields (configs/{group}/), got {values!r}")
        options = _options(root / group)
        option = _chosen(values, options)
        if option is None:  # not a shipped option: the pipeline names the bad value itself
            continue
        where = str(root / group / f"{option}.yaml")
        defaults = options[option]
        _check_keys(group, values, set(defaults) | _optional(group, option, values), where, error)
        for key, value in values.items():
            if key in defaults:
                _check_type(group, option, key, value, defaults[key], where, error)
