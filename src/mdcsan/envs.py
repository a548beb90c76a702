"""Making and checking Gymnasium tasks, one per seed, and saving their state for exact resume.

mdcsan trains on a Gymnasium task whose observation is a 1-D Box (a vector of numbers) and whose
action is a 1-D Box with finite bounds (:func:`check_spaces`); any other task is refused in one
line when it is made.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import parse_env_id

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


def make_env(env_id: str, render_mode: str | None = None) -> gym.Env:
    """``gym.make(env_id)`` with errors that say what to use instead.

    Raises:
        UserError: unknown id; a retired version (the message names the maintained one); a task
            whose spaces are not a Box observation and a bounded Box action.
    """
    try:
        ns, name, version = parse_env_id(env_id)
    except gym.error.Error as err:
        raise UserError(f"{env_id!r} is not a Gymnasium task id (expected e.g. 'Hopper-v5'): {err}") from None
    latest = _latest_version(name, ns)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            env = gym.make(env_id, render_mode=render_mode)
    except (gym.error.Error, ImportError, gym.error.DependencyNotInstalled) as err:
        if latest is not None and latest != env_id:
            raise UserError(
                f"{env_id} is a retired version that cannot run here ({err}); use the maintained {latest} instead"
            ) from None
        raise UserError(f"cannot make task {env_id!r}: {err}; give a registered Gymnasium id such as Hopper-v5, or "
                        "MODULE:ID to import the module that registers your task") from None
    check_spaces(env, env_id)
    return env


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


def check_task(env_id: str) -> TaskSpec:
    """Make the task ``env_id`` once (:func:`make_env`'s checks), close it and return its spec: for
    a command to refuse a bad task in one line before it starts processes that would make it."""
    env = make_env(env_id)
    try:
        return task_spec(env, env_id)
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


def make_envs(env_id: str, n: int) -> tuple[list[gym.Env], TaskSpec]:
    """``n`` independent copies of a task and its spec. Seeding happens at the first reset."""
    envs = [make_env(env_id) for _ in range(n)]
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
