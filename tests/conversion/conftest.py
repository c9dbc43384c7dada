"""Fixtures of the conversion tests."""

import shutil

import h5py
import pytest


def _edited_copy(src, dst, edit):
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        edit(f)
    return dst


@pytest.fixture(scope="session")
def edited_copy():
    """``edited_copy(src, dst, edit)``: copies the hdf5 file ``src`` to ``dst``, applies ``edit(h5py.File)`` to
    the copy and returns ``dst``."""
    return _edited_copy
