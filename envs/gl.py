"""Headless OpenGL selection for MuJoCo (dm_control), done before dm_control is imported.

A user's ``MUJOCO_GL`` is respected. Otherwise EGL is used when libEGL is found, else OSMesa when
libOSMesa is found; with neither, :class:`HeadlessGLError` names the Debian packages to install.
"""

from __future__ import annotations

import ctypes.util
import os

INSTALL_HINT = (
    "install a headless OpenGL backend: 'apt-get install libegl1 libgl1-mesa-dri' for EGL, or "
    "'apt-get install libosmesa6' for OSMesa (then MUJOCO_GL=osmesa), or set MUJOCO_GL yourself"
)


class HeadlessGLError(RuntimeError):
    """No OpenGL backend can render without a display."""


def choose_mujoco_gl() -> str:
    """Set ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) if unset; return the backend in use."""
    backend = os.environ.get("MUJOCO_GL")
    if backend:
        return backend
    if ctypes.util.find_library("EGL"):
        backend = "egl"
    elif ctypes.util.find_library("OSMesa"):
        backend = "osmesa"
    else:
        raise HeadlessGLError(f"no headless OpenGL library found (neither libEGL nor libOSMesa): {INSTALL_HINT}")
    os.environ["MUJOCO_GL"] = backend
    os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend
