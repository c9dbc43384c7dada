"""Where the files the distribution ships beside its code are: the lerobot-train JSON configs, and the source tree
of the packages (which the job's data stages fingerprint).

In a repository checkout (an editable install) the configs are the repository's top-level ``configs/``; a wheel
installs a copy of them as data files, at ``<prefix>/share/lerobot_graphdiff/configs`` (``pyproject.toml``,
``[tool.setuptools.data-files]``).
"""

from __future__ import annotations

import sys
from importlib import metadata
from pathlib import Path

DISTRIBUTION = "lerobot_policy_graphdiff"
# The directory holding the packages lerobot_graphdiff/ and conversion/: the repository root in a checkout,
# site-packages in an installed copy.
SOURCE_ROOT = Path(__file__).resolve().parent.parent
INSTALLED_CONFIGS = ("share", "lerobot_graphdiff", "configs")


def config_dir() -> Path:
    """The shipped configs: the repository's ``configs/`` when this code runs from a checkout, else the copy
    installed with the distribution (``<prefix>/share/lerobot_graphdiff/configs``, found through the
    distribution's record of its files, so user and ``--prefix`` installs are found too)."""
    checkout = SOURCE_ROOT / "configs"
    if (SOURCE_ROOT / "pyproject.toml").is_file() and checkout.is_dir():
        return checkout
    return _installed_config_dir() or Path(sys.prefix).joinpath(*INSTALLED_CONFIGS)


def _installed_config_dir() -> Path | None:
    try:
        files = metadata.distribution(DISTRIBUTION).files or []
    except metadata.PackageNotFoundError:
        return None
    for file in files:
        if tuple(file.parts[-4:-1]) == INSTALLED_CONFIGS:
            path = Path(file.locate()).resolve().parent
            # A distribution of the same name elsewhere on sys.path (an editable install) is not this copy.
            if path.is_dir():
                return path
    return None
