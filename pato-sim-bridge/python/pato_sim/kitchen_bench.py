"""Full-count kitchen check: `python -m pato_sim.kitchen_bench [--seeds 100] [--steps 2000]
[--speed 1.0] [--noise N] [--tasks a,b] [--soft-grip]`.

Runs the scripted expert on every kitchen task (or those listed) for seeds 0..N-1, noise-free
and at the default noise (or at --noise alone), its continuous actions scaled by --speed as the
simulated operator's are, and prints one JSON line per (task, noise) with the success rate and
the mean and median episode length, then the in-process speed of one environment (as
`pato_sim.bench` measures it). Too slow for the unit tests, which use a few seeds.
"""

import argparse
import json
import sys
from collections.abc import Iterator, Sequence

import numpy as np

from pato_sim import bench, registry


def success_rates(seeds: int, noises: Sequence[float], speed: float = 1.0,
                  tasks: Sequence[str] | None = None, soft_grip: bool = False) -> Iterator[dict]:
    env = registry.make("kitchen", 0)
    if soft_grip:
        # MuJoCo's defaults, as before the kitchen's IMPRATIO and NOSLIP_ITERATIONS.
        env.model.opt.impratio, env.model.opt.noslip_iterations = 1.0, 0
    for noise in noises:
        for task in tasks or env.tasks:
            ok, steps = 0, []
            for seed in range(seeds):
                t = env.reset(seed=seed, task=task)
                while not t.done:
                    a = np.array(env.expert_action(task, noise))
                    a[:-1] *= speed
                    t = env.step(a)
                ok += t.success
                steps.append(t.step)
            yield {"task": task, "noise": noise, "speed": speed, "success_rate": ok / seeds,
                   "mean_steps": float(np.mean(steps)), "median_steps": float(np.median(steps))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pato_sim.kitchen_bench")
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--speed", type=float, default=1.0)
    parser.add_argument("--noise", type=float, default=None)
    parser.add_argument("--tasks", default=None, help="comma-separated; default: all")
    parser.add_argument("--soft-grip", action="store_true",
                        help="MuJoCo's default friction impedance and no noslip pass")
    args = parser.parse_args(argv)
    if args.seeds <= 0 or args.steps <= 0 or not args.speed > 0:
        print("--seeds, --steps and --speed must be positive", file=sys.stderr)
        return 2
    env = registry.make("kitchen", 0)
    tasks = args.tasks.split(",") if args.tasks else None
    unknown = [t for t in tasks or [] if t not in env.tasks]
    if unknown:
        print(f"unknown tasks {unknown}; the kitchen's: {list(env.tasks)}", file=sys.stderr)
        return 2
    noises = (args.noise,) if args.noise is not None else (0.0, env.spec["default_expert_noise"])
    for row in success_rates(args.seeds, noises, args.speed, tasks, args.soft_grip):
        print(json.dumps(row), flush=True)
    sps = bench.run("kitchen", args.steps, 0)
    print(json.dumps({"steps_per_second": sps, "steps": args.steps}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
