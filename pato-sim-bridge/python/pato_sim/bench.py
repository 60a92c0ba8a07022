"""In-process speed reference: `python -m pato_sim.bench --env blocks --steps N --seed S`, or
`--factory package.module:callable --options JSON` for a factory's environment.

Runs the same per-step work the worker does for a `step` that also asks for the expert's next
action (action validation, environment step, expert with the default noise, building the
answer dict), minus JSON encoding and the pipe, resetting when an episode is done. An
environment without a scripted expert steps with seeded uniform actions within its bounds, as
`pato-train bench bridge` does then. Prints one line: {"steps_per_second": x, "steps": N}.
"""

import argparse
import json
import sys
import time

import numpy as np

from pato_sim import protocol, registry


def run(env_name: str, steps: int, seed: int, factory: str | None = None, options: dict | None = None) -> float:
    env = registry.make(env_name, seed) if factory is None else registry.load(factory, seed, options)
    noise = env.spec["default_expert_noise"]
    tasks = env.tasks
    episode = 0
    task = tasks[0]
    t = env.reset(seed=seed, task=task)
    try:
        action = env.expert_action(task, noise)
        expert = env.expert_action
    except ValueError:  # no scripted expert
        rng = np.random.default_rng(seed)
        low, high = np.array(env.spec["action_low"]), np.array(env.spec["action_high"])
        action = rng.uniform(low, high).tolist()
        expert = lambda _task, _noise: rng.uniform(low, high).tolist()  # noqa: E731
    start = time.perf_counter()
    for _ in range(steps):
        action = protocol.validate_action(action, env.action_size)
        t = env.step(action)
        message = protocol.transition_message(t)
        if t.done:
            episode += 1
            task = tasks[episode % len(tasks)]
            t = env.reset(seed=None, task=task)
            message = protocol.transition_message(t)
        message["expert_action"] = expert(task, noise)
        action = message["expert_action"]
    elapsed = time.perf_counter() - start
    return steps / elapsed if elapsed > 0 else float("inf")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pato_sim.bench")
    parser.add_argument("--env", default="blocks")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--factory", help="package.module:callable building the environment")
    parser.add_argument("--options", default="{}", help="the factory's keyword arguments as a JSON object")
    args = parser.parse_args(argv)
    if args.factory is None and args.env not in registry.names():
        print(f"unknown environment {args.env!r}; available: {', '.join(registry.names())}",
              file=sys.stderr)
        return 2
    if args.steps <= 0:
        print("--steps must be positive", file=sys.stderr)
        return 2
    sps = run(args.env, args.steps, args.seed, args.factory, json.loads(args.options))
    print(json.dumps({"steps_per_second": sps, "steps": args.steps}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
