"""Reading robomimic hdf5 files (v1.5 low-dim layout, also older v0.1 files) with checks that name the culprit.

The layout of older files is read, but their ``model_file`` must load in the installed robosuite (1.5): files
recorded with robosuite 1.4 (robomimic's v141 datasets) name the grippers' joints differently and are refused,
naming the demo and key.

Only what robomimic itself writes is read: ``data.attrs["env_args"]``, and per demo ``states``, ``actions``,
``attrs["model_file"]``, optionally ``obs`` / ``next_obs``, ``attrs["ep_meta"]`` and ``mask/<filter_key>`` (the names
of :mod:`conversion.robomimic_layout`).
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from conversion.robomimic_layout import (
    ACTIONS,
    ATTR_ENV_ARGS,
    ATTR_EP_META,
    ATTR_MODEL_FILE,
    DATA_GROUP,
    DEMO_PREFIX,
    ENV_KWARGS,
    ENV_NAME,
    MASK_GROUP,
    NEXT_OBS,
    OBS,
    STATES,
)
from lerobot_graphdiff.graph.spec import TaskGraphSpec, get_task_spec

# Where a demo's model_file is, as error messages name it.
MODEL_FILE_KEY = f"attrs/{ATTR_MODEL_FILE}"
logger = logging.getLogger(__name__)


class RobomimicFormatError(ValueError):
    """A robomimic file (or one of its demos) is unusable; the message names the file, demo and key."""

    def __init__(self, path: Path, problem: str, demo: str | None = None, key: str | None = None):
        where = str(path) + (f", demo {demo!r}" if demo else "") + (f", key {key!r}" if key else "")
        super().__init__(f"{where}: {problem}")
        self.path, self.demo, self.key = path, demo, key


@dataclass
class RobomimicDemo:
    """One demo's arrays, validated: finite, non-empty, consistent lengths."""

    name: str
    states: np.ndarray  # (T, 1 + nq + nv)
    actions: np.ndarray  # (T, A) as recorded (OSC_POSE deltas + gripper per robot)
    model_file: str
    next_obs: dict[str, np.ndarray] = field(default_factory=dict)
    obs_shapes: dict[str, tuple[int, ...]] = field(default_factory=dict)  # "obs/<k>", "next_obs/<k>" -> shape
    ep_meta: dict = field(default_factory=dict)  # the ep_meta attribute ({} where a file has none)

    @property
    def num_frames(self) -> int:
        return len(self.states)


def _demo_sort_key(name: str):
    match = re.fullmatch(rf"{re.escape(DEMO_PREFIX)}(\d+)", name)
    return (0, int(match.group(1)), name) if match else (1, 0, name)


class RobomimicFile:
    """An open robomimic hdf5 file. Use as a context manager.

    Raises :class:`RobomimicFormatError` for a file that is not hdf5 / truncated, lacks ``data`` or
    ``env_args``, or names an env this project has no graph spec for.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise RobomimicFormatError(self.path, "file not found")
        try:
            self._h5 = h5py.File(self.path, "r")
        except OSError as err:
            raise RobomimicFormatError(self.path, f"not a readable hdf5 file (truncated or corrupt?): {err}") from None
        try:
            self._check_header()
        except Exception:
            self._h5.close()
            raise

    def _check_header(self) -> None:
        if DATA_GROUP not in self._h5:
            raise RobomimicFormatError(self.path, f"no '{DATA_GROUP}' group: not a robomimic dataset", key=DATA_GROUP)
        env_args_key = f"{DATA_GROUP}.attrs/{ATTR_ENV_ARGS}"
        raw = self._h5[DATA_GROUP].attrs.get(ATTR_ENV_ARGS)
        if raw is None:
            raise RobomimicFormatError(self.path, f"missing {ATTR_ENV_ARGS}: cannot rebuild the sim", key=env_args_key)
        try:
            self.env_args = json.loads(raw)
        except json.JSONDecodeError as err:
            raise RobomimicFormatError(self.path, f"{ATTR_ENV_ARGS} is not JSON: {err}", key=env_args_key) from None
        env_name = self.env_args.get(ENV_NAME)
        try:
            self.spec: TaskGraphSpec = get_task_spec(env_name)
        except ValueError as err:
            raise RobomimicFormatError(self.path, str(err), key=f"{ATTR_ENV_ARGS}/{ENV_NAME}") from None

    def __enter__(self) -> RobomimicFile:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._h5.close()

    @property
    def control_freq(self) -> float:
        return float(self.env_args.get(ENV_KWARGS, {}).get("control_freq", 20))

    def filter_keys(self) -> list[str]:
        """The file's ``mask/<filter_key>`` names (robomimic's train / valid splits), sorted."""
        masks = self._h5.get(MASK_GROUP)
        return sorted(masks.keys()) if masks is not None else []

    def demo_names(self, filter_key: str | None = None) -> list[str]:
        """Demo keys in numeric order, optionally restricted to ``mask/<filter_key>``."""
        if filter_key is None:
            names = list(self._h5[DATA_GROUP].keys())
        else:
            masks = self._h5.get(MASK_GROUP)
            if masks is None or filter_key not in masks:
                available = self.filter_keys()
                raise RobomimicFormatError(
                    self.path,
                    f"no filter key {filter_key!r} (available: {available or 'none'})",
                    key=f"{MASK_GROUP}/{filter_key}",
                )
            names = [n.decode() if isinstance(n, bytes) else str(n) for n in masks[filter_key][()]]
            missing = [n for n in names if n not in self._h5[DATA_GROUP]]
            if missing:
                raise RobomimicFormatError(
                    self.path, f"mask lists demos that do not exist: {missing}", key=f"{MASK_GROUP}/{filter_key}"
                )
        return sorted(names, key=_demo_sort_key)

    def masks_of(self) -> dict[str, list[str]]:
        """Every filter key and its demos (empty if the file has no masks)."""
        masks = self._h5.get(MASK_GROUP)
        if masks is None:
            return {}
        return {k: [n.decode() if isinstance(n, bytes) else str(n) for n in masks[k][()]] for k in masks}

    def read_demo(self, name: str) -> RobomimicDemo:
        """Load and validate one demo: ``states`` and ``actions`` present, finite and of one length, a non-empty
        ``model_file``, every ``obs/<k>`` / ``next_obs/<k>`` finite with one row per state."""
        group = self._h5[DATA_GROUP].get(name)
        if group is None:
            raise RobomimicFormatError(self.path, "no such demo", demo=name)
        states, actions = (self._finite_array(group, name, key) for key in (STATES, ACTIONS))
        if states.ndim != 2 or len(states) == 0:
            raise RobomimicFormatError(
                self.path, f"zero-length or malformed demo (states shape {states.shape})", demo=name, key=STATES
            )
        if len(actions) != len(states):
            raise RobomimicFormatError(
                self.path, f"{len(actions)} actions for {len(states)} states", demo=name, key=ACTIONS
            )
        model_file = group.attrs.get(ATTR_MODEL_FILE)
        if model_file is None or not str(model_file).strip():
            problem = "missing" if model_file is None else "empty"
            raise RobomimicFormatError(
                self.path, f"{problem} {ATTR_MODEL_FILE} attribute", demo=name, key=MODEL_FILE_KEY
            )
        observations = self._observations(group, name, len(states))
        next_obs = {k.split("/", 1)[1]: v for k, v in observations.items() if k.startswith(f"{NEXT_OBS}/")}
        shapes = {k: v.shape for k, v in observations.items()}
        return RobomimicDemo(name, states, actions, str(model_file), next_obs, shapes, self._ep_meta(group, name))

    def _ep_meta(self, group, name: str) -> dict:
        """The demo's ``ep_meta`` attribute as a dict: {} when absent (robomimic files before v1.5) and, with a
        warning, when it is not a JSON object (only this project's own entries are read from it)."""
        raw = group.attrs.get(ATTR_EP_META)
        if raw is None:
            return {}
        try:
            meta = json.loads(raw)
        except (TypeError, ValueError):
            meta = None
        if not isinstance(meta, dict):
            logger.warning("%s, demo %r: attrs/%s is not a JSON object; ignored", self.path, name, ATTR_EP_META)
            return {}
        return meta

    def _finite_array(self, group, name: str, key: str) -> np.ndarray:
        """``group[key]`` as float64; raises if it is missing or holds NaN/inf (naming the first bad step)."""
        if key not in group:
            raise RobomimicFormatError(self.path, f"missing '{key}'", demo=name, key=key)
        value = np.asarray(group[key][()], dtype=np.float64)
        if not np.isfinite(value).all():
            bad = int(np.argwhere(~np.isfinite(value))[0, 0])
            raise RobomimicFormatError(self.path, f"non-finite values (NaN/inf) from step {bad}", demo=name, key=key)
        return value

    def _observations(self, group, name: str, num_frames: int) -> dict[str, np.ndarray]:
        """Every ``obs/<k>`` and ``next_obs/<k>`` array, keyed by that path; each must be finite (if float) and
        have ``num_frames`` rows."""
        out = {}
        for prefix in (OBS, NEXT_OBS):
            for key, dset in group[prefix].items() if prefix in group else ():
                path, value = f"{prefix}/{key}", np.asarray(dset[()])
                if value.ndim == 0 or len(value) != num_frames:
                    raise RobomimicFormatError(
                        self.path, f"shape {value.shape} has not one row per state ({num_frames})", demo=name, key=path
                    )
                if np.issubdtype(value.dtype, np.floating) and not np.isfinite(value).all():
                    raise RobomimicFormatError(self.path, "non-finite values (NaN/inf)", demo=name, key=path)
                out[path] = value
        return out
