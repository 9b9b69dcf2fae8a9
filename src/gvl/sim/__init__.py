"""Simulated robot episodes with known success, from Meta-World (optional extra `sim`).

Real robot datasets live on hubs that tests and fresh machines cannot reach; a generator
of labelled episodes lets anyone reproduce success-detection and ranking results offline.

MuJoCo picks its OpenGL backend when it is first imported, so the headless EGL backend is
chosen here, before anything below can import it (a user's own MUJOCO_GL wins).
"""
from __future__ import annotations

import importlib.util
import os
import sys

from gvl.errors import GVLError

if sys.platform.startswith("linux"):
    os.environ.setdefault("MUJOCO_GL", "egl")

INSTALL_HINT = (
    "install the simulator extra: pip install 'gvl[sim]' (from a clone: .venv/bin/pip install -e '.[sim]'); "
    "headless Linux also needs EGL: apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri"
)


class SimUnavailable(GVLError):
    """Meta-World or MuJoCo is not installed."""


def sim_available() -> bool:
    return all(importlib.util.find_spec(name) is not None for name in ("metaworld", "mujoco"))


def require_sim() -> None:
    if not sim_available():
        raise SimUnavailable(f"Meta-World and MuJoCo are not installed; {INSTALL_HINT}")
