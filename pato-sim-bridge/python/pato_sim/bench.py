"""In-process speed reference: `python -m pato_sim.bench --env blocks --steps N --seed S`.

Runs the same per-step work the worker does for a `step` that also asks for the expert's next
action (action validation, environment step, expert with the default noise, building the
answer dict), minus JSON encoding and the pipe, resetting when an episode is done. Prints one line:
{"steps_per_second": x, "steps": N}.
"""

import argparse
import json
import sys
import time

from pato_sim import protocol, registry


def run(env_name: str, steps: int, seed: int) -> float:
    env = registry.make(env_name, seed)
    noise = env.spec["default_expert_noise"]
    tasks = env.tasks
    episode = 0
    task = tasks[0]
    t = env.reset(seed=seed, task=task)
    action = env.expert_action(task, noise)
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
        message["expert_action"] = env.expert_action(task, noise)
        action = message["expert_action"]
    elapsed = time.perf_counter() - start
    return steps / elapsed if elapsed > 0 else float("inf")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pato_sim.bench")
    parser.add_argument("--env", default="blocks")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.env not in registry.names():
        print(f"unknown environment {args.env!r}; available: {', '.join(registry.names())}",
              file=sys.stderr)
        return 2
    if args.steps <= 0:
        print("--steps must be positive", file=sys.stderr)
        return 2
    sps = run(args.env, args.steps, args.seed)
    print(json.dumps({"steps_per_second": sps, "steps": args.steps}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
