"""Making and checking Gymnasium tasks, one per seed, and saving their state for exact resume.

mdcsan trains on a Gymnasium task whose observation is a 1-D Box (a vector of numbers) and whose
action is a 1-D Box with finite bounds (:func:`check_spaces`); any other task is refused in one
line when it is made. A task is made with the keyword arguments of ``gymnasium.make`` a run gives
(``--env-kwargs``, :attr:`~mdcsan.config.TrainConfig.env_kwargs`); those the task refuses are
refused in one line that names the argument and says what Gymnasium said
(:func:`check_task`).
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import parse_env_id

from .config import spell
from .errors import UserError

#: Tasks mdcsan registers with Gymnasium on import, each a variant of a Gymnasium task: id -> the
#: task it varies. ``AntNoContactForces-v5`` is Ant-v5 observing what Ant-v4 observes by default,
#: and all that gym v3's Ant told its learner under MuJoCo 2 (whose contact forces read as zeros):
#: positions (without x and y) and velocities, 27 values, not Ant-v5's default 105 with the contact
#: forces of every body. Its reward is Ant-v5's, contact cost included. The paper's grids train it
#: for Ant.
VARIANTS: dict[str, str] = {}


def _register_variant(variant_id: str, base_id: str, **kwargs: object) -> None:
    """Register ``variant_id`` as ``base_id`` (its class, time limit and settings) with ``kwargs``
    changed, and record it in :data:`VARIANTS`."""
    base = gym.spec(base_id)
    gym.register(id=variant_id, entry_point=base.entry_point, max_episode_steps=base.max_episode_steps,
                 reward_threshold=base.reward_threshold, kwargs={**base.kwargs, **kwargs})
    VARIANTS[variant_id] = base_id


_register_variant("AntNoContactForces-v5", "Ant-v5", include_cfrc_ext_in_observation=False)


@dataclass(frozen=True)
class TaskSpec:
    """What the learner needs to know of a task. Actions are produced in [-1, 1]^act_dim and
    mapped affinely onto ``[act_low, act_high]``."""

    env_id: str
    obs_dim: int
    act_dim: int
    act_low: np.ndarray
    act_high: np.ndarray
    max_episode_steps: int | None

    def to_env_action(self, a: np.ndarray) -> np.ndarray:
        """Map actions in [-1, 1] (shape [..., act_dim]) onto the task's bounds."""
        return to_bounds(a, self.act_low, self.act_high)


def to_bounds(a: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Map actions in [-1, 1] ``[..., act_dim]`` affinely onto ``[low, high]``, as float32. Computed
    in float64, so bounds of [-1, 1] give back the actor's float32 action exactly."""
    a = np.clip(np.asarray(a, dtype=np.float64), -1.0, 1.0)
    return (low + (a + 1.0) * 0.5 * (high - low)).astype(np.float32)


def _latest_version(name: str, namespace: str | None) -> str | None:
    versions = []
    for env_id in gym.registry:
        ns, n, v = parse_env_id(env_id)
        if n == name and ns == namespace and v is not None:
            versions.append(v)
    if not versions:
        return None
    prefix = f"{namespace}/" if namespace else ""
    return f"{prefix}{name}-v{max(versions)}"


def make_env(env_id: str, render_mode: str | None = None, env_kwargs: Mapping[str, Any] | None = None) -> gym.Env:
    """``gym.make(env_id, **env_kwargs)`` with errors that say what to use instead.

    Raises:
        UserError: unknown id; a retired version (the message names the maintained one); a task
            whose spaces are not a Box observation and a bounded Box action; keyword arguments the
            task refuses (naming the argument and what Gymnasium said).
    """
    try:
        ns, name, version = parse_env_id(env_id)
    except gym.error.Error as err:
        raise UserError(f"{env_id!r} is not a Gymnasium task id (expected e.g. 'Hopper-v5'): {err}") from None
    latest = _latest_version(name, ns)
    kwargs = dict(env_kwargs or {})
    try:
        env = _gym_make(env_id, render_mode, kwargs)
    except (gym.error.Error, ImportError, gym.error.DependencyNotInstalled) as err:
        if latest is not None and latest != env_id:
            raise UserError(
                f"{env_id} is a retired version that cannot run here ({err}); use the maintained {latest} instead"
            ) from None
        raise UserError(f"cannot make task {env_id!r}: {err}; give a registered Gymnasium id such as Hopper-v5, or "
                        "MODULE:ID to import the module that registers your task") from None
    except Exception as err:  # the task's own constructor, on keyword arguments it does not take
        if not kwargs:
            raise
        raise _kwargs_refused(env_id, kwargs, err, lambda kw: _gym_make(env_id, render_mode, kw).close()) from None
    check_spaces(env, env_id)
    return env


def _gym_make(env_id: str, render_mode: str | None, kwargs: Mapping[str, Any]) -> gym.Env:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return gym.make(env_id, render_mode=render_mode, **kwargs)


def _kwargs_refused(env_id: str, kwargs: Mapping[str, Any], err: Exception,
                   attempt: Callable[[dict[str, Any]], object]) -> UserError:
    """The one-line refusal of keyword arguments ``kwargs`` that made ``env_id`` raise ``err``:
    the argument at fault (the first that fails alone in ``attempt``, which raises as making or
    stepping the task with its argument does; all of them where none fails alone), what Gymnasium
    said, and what to change."""
    culprit = dict(kwargs)
    if len(kwargs) > 1:
        for key, value in kwargs.items():
            try:
                attempt({key: value})
            except Exception:
                culprit = {key: value}
                break
    said = " ".join(f"{type(err).__name__}: {err}".split())
    if isinstance(err, TypeError) and "unexpected keyword argument" in str(err):
        fix = f"give only keywords that {env_id} takes (its Gymnasium documentation lists them)"
    elif isinstance(err, OSError):
        fix = ("give a file that exists: ./PATH or /PATH from the working directory, or the bare name of a model "
               "Gymnasium ships (e.g. walker2d.xml)")
    else:
        fix = f"give a value of the type {env_id} takes (its Gymnasium documentation lists them)"
    return UserError(f"{spell('env_kwargs', culprit)}: {env_id} refused it ({said}); {fix}")


def check_spaces(env: gym.Env, env_id: str) -> None:
    """Raise :class:`UserError` unless the task has a 1-D Box observation and a bounded 1-D Box
    action."""
    obs, act = env.observation_space, env.action_space
    if not isinstance(obs, gym.spaces.Box) or len(obs.shape) != 1:
        raise UserError(f"{env_id} has observation space {obs}; mdcsan needs a 1-D Box observation, a vector of "
                        "numbers (not an image, nor a discrete or composite space): choose such a task, or flatten "
                        "its observations with a wrapper")
    if not isinstance(act, gym.spaces.Box) or len(act.shape) != 1:
        raise UserError(f"{env_id} has action space {act}; mdcsan needs a 1-D Box (continuous) action: choose a "
                        "continuous-control task such as Hopper-v5")
    if not (np.all(np.isfinite(act.low)) and np.all(np.isfinite(act.high))):
        raise UserError(f"{env_id} has an unbounded action space {act}; mdcsan needs finite action bounds: wrap the "
                        "task to clip its actions to a finite range")


def check_task(env_id: str, env_kwargs: Mapping[str, Any] | None = None) -> TaskSpec:
    """Make the task ``env_id`` once (:func:`make_env`'s checks), close it and return its spec: for
    a command to refuse a bad task in one line before it starts processes that would make it. With
    ``env_kwargs``, the task is also reset and stepped once (the action at the middle of its
    bounds), so that a value it stores unchecked (a weight given as text) is refused here, not in
    the middle of a run."""
    env = make_env(env_id, env_kwargs=env_kwargs)
    try:
        spec = task_spec(env, env_id)
        if env_kwargs:
            try:
                _step_once(env, spec)
            except Exception as err:
                raise _kwargs_refused(env_id, env_kwargs, err, lambda kw: _step_new(env_id, kw)) from None
        return spec
    finally:
        env.close()


def _step_once(env: gym.Env, spec: TaskSpec) -> None:
    env.reset(seed=0)
    env.step(((spec.act_low + spec.act_high) / 2).astype(env.action_space.dtype))


def _step_new(env_id: str, kwargs: Mapping[str, Any]) -> None:
    env = _gym_make(env_id, None, kwargs)
    try:
        _step_once(env, task_spec(env, env_id))
    finally:
        env.close()


def task_spec(env: gym.Env, env_id: str) -> TaskSpec:
    spec = env.spec
    return TaskSpec(
        env_id=env_id,
        obs_dim=int(env.observation_space.shape[0]),  # type: ignore[index]  # Box spaces: check_spaces
        act_dim=int(env.action_space.shape[0]),  # type: ignore[index]  # Box spaces: check_spaces
        act_low=env.action_space.low.astype(np.float64),  # type: ignore[attr-defined]  # Box spaces: check_spaces
        act_high=env.action_space.high.astype(np.float64),  # type: ignore[attr-defined]  # Box spaces: check_spaces
        max_episode_steps=spec.max_episode_steps if spec is not None else None,
    )


def make_envs(env_id: str, n: int, env_kwargs: Mapping[str, Any] | None = None) -> tuple[list[gym.Env], TaskSpec]:
    """``n`` independent copies of a task made with ``env_kwargs`` and its spec, the keyword
    arguments checked first (:func:`check_task`). Seeding happens at the first reset."""
    if env_kwargs:
        check_task(env_id, env_kwargs)
    envs = [make_env(env_id, env_kwargs=env_kwargs) for _ in range(n)]
    return envs, task_spec(envs[0], env_id)


#: Wrappers that hold no state of their own that resuming needs (``TimeLimit``'s step count is
#: saved): the ones ``gym.make`` adds.
_PLAIN_WRAPPERS = (gym.wrappers.TimeLimit, gym.wrappers.OrderEnforcing, gym.wrappers.PassiveEnvChecker)


def _wrappers(env: gym.Env) -> list[gym.Wrapper]:
    chain, e = [], env
    while isinstance(e, gym.Wrapper):
        chain.append(e)
        e = e.env
    return chain


def _time_limit(env: gym.Env) -> gym.wrappers.TimeLimit | None:
    return next((w for w in _wrappers(env) if isinstance(w, gym.wrappers.TimeLimit)), None)


def get_env_state(env: gym.Env) -> dict | None:
    """The task's full state (simulator state, elapsed steps, random generator), or ``None`` when
    this kind of task cannot be saved. Gymnasium's MuJoCo tasks save their integration state
    (positions, velocities, actuator state, warm start); its classic-control tasks a copy of their
    ``state``. Any other task, or one behind a wrapper other than those ``gym.make`` adds, may hold
    state that cannot be known, and gives ``None``."""
    base = env.unwrapped
    module = type(base).__module__
    if not all(type(w) in _PLAIN_WRAPPERS for w in _wrappers(env)):
        return None
    state: dict = {"np_random": copy.deepcopy(base.np_random.bit_generator.state)}
    limit = _time_limit(env)
    state["elapsed_steps"] = limit._elapsed_steps if limit is not None else None
    if module.startswith("gymnasium.envs.mujoco.") and hasattr(base, "model") and hasattr(base, "data"):
        import mujoco

        kind = mujoco.mjtState.mjSTATE_INTEGRATION
        buf = np.empty(mujoco.mj_stateSize(base.model, kind), dtype=np.float64)
        mujoco.mj_getState(base.model, base.data, buf, kind)
        state["mujoco"] = buf.tolist()
    elif module.startswith("gymnasium.envs.classic_control.") and hasattr(base, "state") and not callable(base.state):
        state["state"] = np.asarray(base.state, dtype=np.float64).tolist()
        if hasattr(base, "last_u"):
            state["last_u"] = None if base.last_u is None else float(np.asarray(base.last_u).reshape(-1)[0])
    else:
        return None
    return state


def set_env_state(env: gym.Env, state: dict) -> None:
    """Restore what :func:`get_env_state` saved into a task that has been reset once."""
    base = env.unwrapped
    base.np_random.bit_generator.state = state["np_random"]
    limit = _time_limit(env)
    if limit is not None:
        limit._elapsed_steps = state["elapsed_steps"]
    if "mujoco" in state:
        import mujoco

        buf = np.asarray(state["mujoco"], dtype=np.float64)
        mujoco.mj_setState(base.model, base.data, buf,  # type: ignore[attr-defined]  # a MujocoEnv's own
                           mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(base.model, base.data)  # type: ignore[attr-defined]  # a MujocoEnv's own
    else:
        base.state = np.asarray(state["state"], dtype=np.float64)  # type: ignore[attr-defined]  # classic control's
        if "last_u" in state:
            base.last_u = state["last_u"]  # type: ignore[attr-defined]  # a classic-control env's own


def reset_all(envs: Sequence[gym.Env], seeds: Sequence[int | None]) -> np.ndarray:
    """Reset every task (seeded where a seed is given); observations ``[n, obs_dim]``."""
    return np.stack([env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)]).astype(np.float64)
