"""Named environment factories: `make(name, seed)` builds a ready-to-use Environment.

Add an environment by writing a task (tasks/), an expert (experts/) and a factory here.
"""

from pato_sim.env import Environment


def _blocks(seed):
    from pato_sim.experts.blocks_expert import BlocksExpert
    from pato_sim.tasks.blocks import BlocksTask
    return Environment(BlocksTask(), BlocksExpert(), seed)


def _kitchen(seed):
    from pato_sim.experts.kitchen_expert import KitchenExpert
    from pato_sim.tasks.kitchen import KitchenEnvironment, KitchenTask
    return KitchenEnvironment(KitchenTask(), KitchenExpert(), seed)


_FACTORIES = {
    "blocks": _blocks,
    "kitchen": _kitchen,
}


def names():
    return sorted(_FACTORIES)


def make(name, seed=None):
    try:
        factory = _FACTORIES[name]
    except KeyError:
        raise KeyError(f"unknown environment {name!r}, available: {names()}") from None
    return factory(seed)
