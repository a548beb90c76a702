"""Headless MP4 rendering of a Hopper episode, read back frame by frame."""

import sys

import numpy as np
import pytest

from mdcsan import video
from mdcsan.errors import UserError


@pytest.fixture(scope="module")
def backend():
    try:
        return video.select_gl_backend()
    except UserError as err:
        pytest.skip(str(err))


def test_render_hopper_episode(tmp_path, backend):
    import imageio.v2 as imageio

    rng = np.random.default_rng(0)
    observations = []

    def act(obs):
        observations.append(obs)
        return rng.uniform(-1.0, 1.0, size=3)

    out = video.render_episode("Hopper-v5", act, tmp_path / "clips" / "hopper.mp4", seed=3, max_steps=20,
                               width=160, height=128)
    assert out == tmp_path / "clips" / "hopper.mp4"
    assert all(o.shape == (11,) for o in observations) and 1 <= len(observations) <= 20
    with imageio.get_reader(out, format="FFMPEG") as reader:
        assert reader.get_meta_data()["fps"] == 125  # Hopper-v5 renders in real time: 1 / 0.008 s
        frames = np.stack(list(reader.iter_data()))
    assert frames.shape == (len(observations) + 1, 128, 160, 3)
    assert frames.std() > 20  # a scene, not a blank image
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 0.5  # the Hopper moved


def test_action_shape_is_checked(tmp_path, backend):
    with pytest.raises(ValueError, match="act returned an action of shape"):
        video.render_episode("Hopper-v5", lambda obs: np.zeros(2), tmp_path / "x.mp4", max_steps=1, width=32, height=32)


@pytest.mark.parametrize("kwargs, message", [
    ({"out": "clip.gif"}, "must end in .mp4"),
    ({"width": 101}, "must be even"),
    ({"max_steps": 0}, "max_steps must be at least 1"),
    ({"fps": 0}, "fps must be at least 1"),
])
def test_arguments_are_checked(tmp_path, kwargs, message):
    args = {"env_id": "Hopper-v5", "act": np.zeros_like, "out": tmp_path / "clip.mp4", **kwargs}
    with pytest.raises(UserError, match=message):
        video.render_episode(**args)


def test_unknown_task(tmp_path, backend):
    with pytest.raises(UserError, match="cannot make task 'NoSuchTask-v0'"):
        video.render_episode("NoSuchTask-v0", np.zeros_like, tmp_path / "clip.mp4")


def test_missing_mp4_writer(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import fails as if not installed
    with pytest.raises(UserError, match=r"pip install -e '\.\[video\]' in the mdcsan checkout"):
        video.render_episode("Hopper-v5", np.zeros_like, tmp_path / "clip.mp4")


def test_missing_backend(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    monkeypatch.setattr(video, "_backend_renders", lambda name: False)
    video.select_gl_backend.cache_clear()
    try:
        with pytest.raises(UserError, match="apt-get install libosmesa6"):
            video.select_gl_backend()
    finally:
        video.select_gl_backend.cache_clear()
