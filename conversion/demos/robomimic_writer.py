"""Writing demos in robomimic's v1.5 low-dim hdf5 layout (:mod:`conversion.robomimic_layout`)."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from conversion.robomimic_layout import (
    ACTIONS,
    ATTR_ENV_ARGS,
    ATTR_EP_META,
    ATTR_MODEL_FILE,
    ATTR_NUM_SAMPLES,
    ATTR_TOTAL,
    DATA_GROUP,
    DEMO_PREFIX,
    DONES,
    ENV_KWARGS,
    ENV_NAME,
    ENV_TYPE,
    ENV_VERSION,
    MASK_GROUP,
    NEXT_OBS,
    OBS,
    REWARDS,
    ROBOSUITE_ENV_TYPE,
    STATES,
    TRAIN_MASK,
    VALID_MASK,
    low_dim_obs_keys,
    robosuite_obs_key,
)

VALID_FRACTION = 0.1


def robomimic_obs(robosuite_obs: dict, num_robots: int) -> dict[str, np.ndarray]:
    """Pick (and rename) robomimic's low-dim keys out of a robosuite observation dict."""
    out = {}
    for key in low_dim_obs_keys(num_robots):
        source = robosuite_obs_key(key)
        if source not in robosuite_obs:
            raise KeyError(f"robosuite observation has no {source!r} (needed for robomimic key {key!r})")
        out[key] = np.asarray(robosuite_obs[source], dtype=np.float64).copy()
    return out


def make_env_args(env_name: str, env_version: str, env_kwargs: dict) -> dict:
    """robomimic's ``env_args`` dict (stored JSON-encoded in ``data.attrs["env_args"]``)."""
    return {ENV_NAME: env_name, ENV_VERSION: env_version, ENV_TYPE: ROBOSUITE_ENV_TYPE, ENV_KWARGS: env_kwargs}


@dataclass
class DemoRecord:
    """One demo's arrays in recording order: ``obs[k][t]`` is seen before ``actions[t]``, ``next_obs[k][t]`` after."""

    states: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    obs: list[dict[str, np.ndarray]] = field(default_factory=list)
    next_obs: list[dict[str, np.ndarray]] = field(default_factory=list)
    model_file: str = ""
    ep_meta: dict = field(default_factory=dict)

    def add_step(self, state, obs, action, reward, next_obs) -> None:
        self.states.append(np.asarray(state, dtype=np.float64).copy())
        self.obs.append(obs)
        self.actions.append(np.asarray(action, dtype=np.float64).copy())
        self.rewards.append(float(reward))
        self.next_obs.append(next_obs)

    def __len__(self) -> int:
        return len(self.states)


def split_train_valid(demo_keys: list[str], valid_fraction: float = VALID_FRACTION) -> tuple[list[str], list[str]]:
    """robomimic's 90/10 split (last demos go to valid), with at least one valid demo when there are >= 2."""
    num_valid = int(round(len(demo_keys) * valid_fraction))
    if len(demo_keys) >= 2:
        num_valid = max(1, num_valid)
    num_valid = min(num_valid, len(demo_keys) - 1) if demo_keys else 0
    cut = len(demo_keys) - num_valid
    return demo_keys[:cut], demo_keys[cut:]


class RobomimicWriter:
    """Writes demos to ``path`` in robomimic's layout; use as a context manager.

    Everything goes to a temporary file next to ``path`` that is renamed to ``path`` only when the ``with``
    block ends without an exception; on any exception (Ctrl-C included) the temporary file is deleted and an
    existing ``path`` is left untouched.
    """

    def __init__(self, path: str | Path, env_args: dict):
        self.path = Path(path)
        self.env_args = env_args
        self._tmp_path = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self._h5: h5py.File | None = None
        self._demo_keys: list[str] = []  # the demos added here, split 90/10 at the end
        self._copied_masks: dict[str, list[str]] = {TRAIN_MASK: [], VALID_MASK: []}  # copied demos keep theirs
        self._total = 0

    def __enter__(self) -> RobomimicWriter:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._h5 = h5py.File(self._tmp_path, "w")
        self._h5.create_group(DATA_GROUP)
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                self._finish()
                self._h5.close()
                os.replace(self._tmp_path, self.path)
        finally:
            if self._h5 is not None and self._h5.id.valid:
                self._h5.close()
            self._tmp_path.unlink(missing_ok=True)

    @property
    def num_demos(self) -> int:
        """The demos added with :meth:`add_demo` (copied ones not counted)."""
        return len(self._demo_keys)

    def _next_key(self) -> str:
        return f"{DEMO_PREFIX}{len(self._h5[DATA_GROUP])}"

    def copy_demos_from(self, path: str | Path) -> int:
        """Copy every demo of the robomimic file ``path`` as it is (renumbered after those already written), each
        in the mask it has there (robomimic's ``mask/train`` / ``mask/valid``); returns how many. The file must
        have been recorded in the same env (``env_args``), and every demo must be in one of the two masks."""
        try:
            return self._copy_demos(path)
        except (OSError, KeyError) as err:
            raise ValueError(f"{path}: not a robomimic file with {DATA_GROUP} env_args and both masks ({err})") from err

    def _copy_demos(self, path: str | Path) -> int:
        with h5py.File(path, "r") as source:
            source_args = json.loads(source[DATA_GROUP].attrs[ATTR_ENV_ARGS])
            if source_args != json.loads(json.dumps(self.env_args)):  # as stored: tuples become lists
                raise ValueError(f"{path}: recorded with other env_args than {self.path}: {source_args}")
            masks = {name: {key.decode() for key in source[MASK_GROUP][name][()]} for name in self._copied_masks}
            names = sorted(source[DATA_GROUP], key=lambda name: int(name.removeprefix(DEMO_PREFIX)))
            for name in names:
                mask = next((m for m, keys in masks.items() if name in keys), None)
                if mask is None:
                    raise ValueError(
                        f"{path}: {DATA_GROUP}/{name} is in neither {MASK_GROUP}/{TRAIN_MASK} nor /{VALID_MASK}"
                    )
                key = self._next_key()
                source.copy(source[DATA_GROUP][name], self._h5[DATA_GROUP], name=key)
                self._copied_masks[mask].append(key)
                self._total += int(source[DATA_GROUP][name].attrs[ATTR_NUM_SAMPLES])
        return len(names)

    def add_demo(self, demo: DemoRecord) -> str:
        """Append one demo as ``data/demo_<i>``; returns its key."""
        if len(demo) == 0:
            raise ValueError(f"{self.path}: refusing to write an empty demo")
        key = self._next_key()
        group = self._h5[DATA_GROUP].create_group(key)
        steps = len(demo)
        group.attrs[ATTR_NUM_SAMPLES] = steps
        group.attrs[ATTR_MODEL_FILE] = demo.model_file
        group.attrs[ATTR_EP_META] = json.dumps(demo.ep_meta)
        group.create_dataset(STATES, data=np.stack(demo.states))
        group.create_dataset(ACTIONS, data=np.stack(demo.actions))
        group.create_dataset(REWARDS, data=np.asarray(demo.rewards, dtype=np.float64))
        dones = np.zeros(steps, dtype=np.int64)
        dones[-1] = 1
        group.create_dataset(DONES, data=dones)
        for prefix, frames in ((OBS, demo.obs), (NEXT_OBS, demo.next_obs)):
            obs_group = group.create_group(prefix)
            for obs_key in frames[0]:
                obs_group.create_dataset(obs_key, data=np.stack([frame[obs_key] for frame in frames]))
        self._demo_keys.append(key)
        self._total += steps
        return key

    def _finish(self) -> None:
        data = self._h5[DATA_GROUP]
        data.attrs[ATTR_TOTAL] = self._total
        data.attrs[ATTR_ENV_ARGS] = json.dumps(self.env_args)
        train, valid = split_train_valid(self._demo_keys)
        masks = self._h5.create_group(MASK_GROUP)
        masks.create_dataset(TRAIN_MASK, data=np.array(self._copied_masks[TRAIN_MASK] + train, dtype="S"))
        masks.create_dataset(VALID_MASK, data=np.array(self._copied_masks[VALID_MASK] + valid, dtype="S"))
