"""Environments by name or by factory.

`make(name, seed)` builds a built-in environment; `load(factory, seed, options)` builds one from
any importable `package.module:callable`, called as `callable(seed=seed, **options)`. The
built-ins are factories of this module (`pato_sim.registry:blocks`), so both go through `load`
and the same check of the worker's environment interface (`check_interface`).

The interface (what `pato_sim.worker` calls; `pato_sim.env.Environment` is the reference):
- `spec`: a dict with the keys of `SPEC_KEYS` (see PROTOCOL.md, `hello`);
- `tasks` (a tuple of task names) and `action_size`;
- `reset(seed, task, perturb)`, `step(action)` and `set_state(state)`, each returning a
  `pato_sim.protocol.Transition`; `get_state()` returning a JSON-serialisable dict;
- `expert_action(task, noise)` returning a list of floats, or raising `ValueError` when the
  environment has no scripted expert;
- an attribute `inject_nonfinite` (None), which the worker's test hook sets.

Add a built-in environment by writing a task (tasks/: a `tasks.base.LabelledTask`, which is a
dm_control composer task), an expert (experts/) and a factory here.
"""

import importlib
from typing import Any

from pato_sim.env import Environment

SPEC_KEYS = (
    "name", "observation_size", "observation_slices", "observation_names", "action_size",
    "action_low", "action_high", "action_names", "control_hz", "max_episode_steps", "tasks",
    "subtasks", "default_expert_noise", "gripper",
)
# Keys a spec may leave out: `robot_state_size` (without it a dataset keeps the whole
# observation as the robot's state).
OPTIONAL_SPEC_KEYS = ("robot_state_size",)
_METHODS = ("reset", "step", "expert_action", "get_state", "set_state")


class FactoryError(Exception):
    """An environment factory that cannot be loaded, raises, or returns something that does not
    fit the worker's interface. The message names the factory and what is wrong."""


def blocks(seed: int | None = None, seen_tasks: list[str] | None = None) -> Environment:
    """`seen_tasks`: the tasks the labels call seen (default: D_pre's, both)."""
    from pato_sim.experts.blocks_expert import BlocksExpert
    from pato_sim.tasks.blocks import BlocksTask
    return Environment(BlocksTask(seen_tasks), BlocksExpert(), seed)


def kitchen(seed: int | None = None, seen_tasks: list[str] | None = None) -> Environment:
    """`seen_tasks`: the tasks the labels call seen (default: D_pre's split, DPRE_TASKS)."""
    from pato_sim.experts.kitchen_expert import KitchenExpert
    from pato_sim.tasks.kitchen import KitchenTask
    return Environment(KitchenTask(seen_tasks), KitchenExpert(), seed)


_BUILT_IN = {"blocks": "pato_sim.registry:blocks", "kitchen": "pato_sim.registry:kitchen"}


def names() -> list[str]:
    return sorted(_BUILT_IN)


def make(name: str, seed: int | None = None) -> Any:
    try:
        factory = _BUILT_IN[name]
    except KeyError:
        raise KeyError(f"unknown environment {name!r}, available: {names()}") from None
    return load(factory, seed)


def load(factory: str, seed: int | None = None, options: dict | None = None) -> Any:
    """Imports `package.module:callable`, calls it with `seed` and `options` as keywords, and
    checks what it returns."""
    module_name, sep, attr = factory.partition(":")
    if not sep or not module_name or not attr:
        raise FactoryError(f"factory {factory!r}: expected 'package.module:callable'")
    if options is not None and not isinstance(options, dict):
        raise FactoryError(f"factory {factory!r}: options must be a table of keywords, got {type(options).__name__}")
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise FactoryError(f"factory {factory!r}: cannot import {module_name!r} ({e}); install it in the bridge's Python (or name one with PATO_PYTHON)") from None
    fn = getattr(module, attr, None)
    if not callable(fn):
        raise FactoryError(f"factory {factory!r}: module {module_name!r} has no callable {attr!r}")
    try:
        env = fn(seed=seed, **(options or {}))
    except Exception as e:  # the factory is someone else's code: report whatever it raised
        raise FactoryError(f"factory {factory!r} raised {type(e).__name__}: {e}") from None
    check_interface(env, factory)
    return env


def check_interface(env: Any, factory: str) -> None:
    """Raises FactoryError naming `factory` unless `env` has the worker's environment interface."""
    missing = [m for m in _METHODS if not callable(getattr(env, m, None))]
    missing += [a for a in ("spec", "tasks", "action_size") if not hasattr(env, a)]
    if missing:
        raise FactoryError(f"factory {factory!r} returned a {type(env).__name__} without {', '.join(missing)}")
    spec = env.spec
    if not isinstance(spec, dict):
        raise FactoryError(f"factory {factory!r}: spec must be a dict, got {type(spec).__name__}")
    absent = [k for k in SPEC_KEYS if k not in spec]
    if absent:
        hint = (" (`gripper`: whether the action's last dimension is a gripper command, true or false)"
                if "gripper" in absent else "")
        raise FactoryError(f"factory {factory!r}: spec lacks {', '.join(absent)}{hint}")
    if not isinstance(spec["gripper"], bool):
        raise FactoryError(f"factory {factory!r}: spec's gripper must be true or false, got {spec['gripper']!r}")
    if list(env.tasks) != list(spec["tasks"]) or env.action_size != spec["action_size"]:
        raise FactoryError(f"factory {factory!r}: tasks and action_size differ from the spec's")
    if not hasattr(env, "inject_nonfinite"):
        env.inject_nonfinite = None
