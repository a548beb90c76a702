"""Render one episode of a Gymnasium MuJoCo task to an MP4 file, headless.

Rendering needs an offscreen OpenGL backend: MuJoCo's ``MUJOCO_GL`` selects it. If the user has not
set it, :func:`select_gl_backend` picks the first of EGL and OSMesa that renders here and sets it.
Gymnasium reads ``MUJOCO_GL`` when an environment first renders and PyOpenGL fixes its platform
for the whole process when first imported, so the choice is made before either happens, whether
or not ``mujoco`` is already imported. On Debian, EGL needs ``libegl1 libegl-mesa0 libopengl0
libgl1-mesa-dri`` (or a GPU driver's EGL), OSMesa needs ``libosmesa6``.

Writing MP4 needs ``imageio`` and ``imageio-ffmpeg`` (which ships an ffmpeg binary): the ``video``
extra, ``pip install -e '.[video]'`` in the checkout.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from .errors import UserError

#: Headless backends tried, in order, when ``MUJOCO_GL`` is not set.
HEADLESS_BACKENDS = ("egl", "osmesa")

_PROBE = """
import mujoco
model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
with mujoco.Renderer(model, 16, 16) as renderer:
    renderer.update_scene(mujoco.MjData(model))
    renderer.render()
"""


def _backend_renders(name: str) -> bool:
    """Whether MuJoCo renders a tiny scene with ``MUJOCO_GL=name``, tried in a child process so that
    a failure leaves this process's OpenGL platform unset."""
    env = {**os.environ, "MUJOCO_GL": name}
    env.pop("PYOPENGL_PLATFORM", None)
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE], check=False, env=env, capture_output=True, timeout=120)
    except subprocess.TimeoutExpired:
        return False
    return done.returncode == 0


@functools.cache
def select_gl_backend() -> str:
    """The OpenGL backend MuJoCo renders with: ``MUJOCO_GL`` when set (the user's choice is kept),
    else the backend PyOpenGL is already bound to (``PYOPENGL_PLATFORM``), else the first of
    :data:`HEADLESS_BACKENDS` that renders here, which is then written to ``MUJOCO_GL``.

    Raises :class:`UserError` naming the packages to install when none renders.
    """
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    platform = os.environ.get("PYOPENGL_PLATFORM", "").lower()
    candidates = (platform,) if platform in HEADLESS_BACKENDS else HEADLESS_BACKENDS
    for name in candidates:
        if _backend_renders(name):
            os.environ["MUJOCO_GL"] = name
            return name
    raise UserError(
        f"no headless OpenGL backend renders here (tried MUJOCO_GL={', '.join(candidates)}): install EGL "
        "(Debian/Ubuntu: apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0) or OSMesa (apt-get install "
        "libosmesa6), or set MUJOCO_GL=glfw on a machine with a display"
    )


def _imageio_ffmpeg():
    """``imageio.v2`` once it is known to have an ffmpeg to write MP4 with."""
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg
    except ImportError as err:
        raise UserError(f"writing MP4 needs imageio and imageio-ffmpeg ({err}): "
                        "pip install -e '.[video]' in the mdcsan checkout "
                        "(or pip install imageio imageio-ffmpeg)") from err
    try:
        imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError as err:
        raise UserError(f"imageio-ffmpeg finds no ffmpeg binary ({err}): reinstall imageio-ffmpeg, "
                        "or install ffmpeg (apt-get install ffmpeg)") from err
    return imageio


def render_episode(
    env_id: str,
    act: Callable[[np.ndarray], np.ndarray],
    out: str | os.PathLike,
    seed: int = 0,
    max_steps: int = 1000,
    fps: int | None = None,
    width: int = 480,
    height: int = 480,
    env_kwargs: Mapping[str, Any] | None = None,
) -> Path:
    """Run one episode of ``env_id`` with ``act`` and write its frames to the MP4 file ``out``.

    ``act`` maps the raw observation ``[obs_dim]`` to an action ``[act_dim]``. The environment is
    reset with ``seed``; the episode stops at termination, truncation or after ``max_steps``
    actions. The video holds the frame after reset and one frame after each action (so
    ``steps + 1`` frames of ``height x width`` RGB) at ``fps`` frames per second, by default the
    task's ``render_fps`` (real time). ``width`` and ``height`` must be even (H.264 with 4:2:0
    chroma). The task is made with the keyword arguments ``env_kwargs`` of ``gymnasium.make``.
    Returns ``out`` as a :class:`~pathlib.Path`.
    """
    out = Path(out)
    if out.suffix.lower() != ".mp4":
        raise UserError(f"the video file must end in .mp4, got {out}")
    if width < 2 or height < 2 or width % 2 or height % 2:
        raise UserError(f"width and height must be even and at least 2 (H.264), got {width} x {height}")
    if max_steps < 1:
        raise UserError(f"max_steps must be at least 1, got {max_steps}")
    if fps is not None and fps < 1:
        raise UserError(f"fps must be at least 1, got {fps}")
    imageio = _imageio_ffmpeg()
    backend = select_gl_backend()
    try:
        env = gym.make(env_id, render_mode="rgb_array", width=width, height=height, **(env_kwargs or {}))
    except gym.error.Error as err:
        raise UserError(f"cannot make task {env_id!r} ({err}): "
                        "pass a Gymnasium MuJoCo task id such as Hopper-v5") from err
    except TypeError as err:
        raise UserError(f"task {env_id!r} takes no width and height ({err}): "
                        "render_episode renders Gymnasium MuJoCo tasks such as Hopper-v5") from err
    try:
        obs, _ = env.reset(seed=seed)
        try:
            first = env.render()
        except Exception as err:  # the OpenGL backend fails only here, with backend-specific errors
            raise UserError(f"rendering {env_id} with MUJOCO_GL={backend} failed ({err}): set MUJOCO_GL to a "
                            "backend that works here (egl, osmesa) and install its libraries") from err
        out.parent.mkdir(parents=True, exist_ok=True)
        rate = fps if fps is not None else int(env.metadata.get("render_fps", 30))
        with imageio.get_writer(out, format="FFMPEG", fps=rate, codec="libx264", pixelformat="yuv420p",
                                macro_block_size=2) as writer:
            writer.append_data(first)
            for _ in range(max_steps):
                action = np.asarray(act(obs), dtype=env.action_space.dtype)
                if action.shape != env.action_space.shape:
                    raise ValueError(f"act returned an action of shape {action.shape}; {env_id} takes "
                                     f"{env.action_space.shape}")
                obs, _, terminated, truncated, _ = env.step(action)
                writer.append_data(env.render())
                if terminated or truncated:
                    break
    finally:
        env.close()
    return out
