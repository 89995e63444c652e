"""Which Hydra launcher a ``train.py -m`` command line asks for, and whether its plugin is installed.

Hydra answers a launcher whose plugin is missing with a long ``ConfigCompositionException``
("Could not find 'hydra/launcher/submitit_slurm'"). :func:`missing_launcher_message` looks at
the command line before Hydra starts and, for the cluster launchers this project documents
(docs/cluster.md), returns one message naming the extra to install; ``train.py`` prints it and
exits with status 2.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from typing import Sequence


@dataclass(frozen=True)
class LauncherPlugin:
    """A Hydra launcher plugin: the module Hydra discovers and the pip package that ships it."""

    module: str
    package: str
    extra: str


SUBMITIT = LauncherPlugin("hydra_plugins.hydra_submitit_launcher", "hydra-submitit-launcher", "cluster")
RAY = LauncherPlugin("hydra_plugins.hydra_ray_launcher", "hydra-ray-launcher", "cluster")

# launcher name on the command line (plugin names and this project's presets in configs/hydra/launcher/)
LAUNCHERS: dict[str, LauncherPlugin] = {
    "submitit_slurm": SUBMITIT,
    "submitit_local": SUBMITIT,
    "slurm": SUBMITIT,
    "ray": RAY,
    "ray_aws": RAY,
}


def requested_launcher(argv: Sequence[str]) -> str | None:
    """The launcher named by ``hydra/launcher=NAME`` (also ``+``/``++``/``override`` forms), or None."""
    name = None
    for arg in argv:
        key, sep, value = arg.partition("=")
        if sep and key.lstrip("+").removeprefix("override ").strip() == "hydra/launcher":
            name = value.strip()
    return name


def plugin_installed(plugin: LauncherPlugin) -> bool:
    try:
        return importlib.util.find_spec(plugin.module) is not None
    except (ImportError, ValueError):
        return False


def missing_launcher_message(argv: Sequence[str]) -> str | None:
    """A message naming the extra to install when the requested launcher's plugin is missing, else None."""
    name = requested_launcher(argv)
    plugin = LAUNCHERS.get(name or "")
    if plugin is None or plugin_installed(plugin):
        return None
    alone = "(the submitit launcher alone, without Ray: pip install -e \".[slurm]\")\n" if plugin is SUBMITIT else ""
    return (f"train.py: hydra/launcher={name} needs the Hydra plugin '{plugin.package}', which is not installed.\n"
            f"Install the cluster extra:  pip install -e \".[{plugin.extra}]\"   (or: pip install {plugin.package})\n"
            f"{alone}Without it, sweeps run on this machine with the default launcher (joblib, 2 jobs). "
            "See docs/cluster.md.")
