"""Full-count kitchen check: `python -m pato_sim.kitchen_bench [--seeds 100] [--steps 2000]`.

Runs the scripted expert on every kitchen task for seeds 0..N-1, noise-free and at the default
noise, and prints one JSON line per (task, noise) with the success rate and mean episode
length, then the in-process speed of one environment (as `pato_sim.bench` measures it). Too
slow for the unit tests, which use a few seeds.
"""

import argparse
import json
import sys

from pato_sim import bench, registry


def success_rates(seeds, noises):
    env = registry.make("kitchen", 0)
    for noise in noises:
        for task in env.tasks:
            ok, steps = 0, 0
            for seed in range(seeds):
                t = env.reset(seed=seed, task=task)
                while not t.done:
                    t = env.step(env.expert_action(task, noise))
                ok += t.success
                steps += t.step
            yield {"task": task, "noise": noise, "success_rate": ok / seeds,
                   "mean_steps": steps / seeds}


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m pato_sim.kitchen_bench")
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args(argv)
    if args.seeds <= 0 or args.steps <= 0:
        print("--seeds and --steps must be positive", file=sys.stderr)
        return 2
    noise = registry.make("kitchen", 0).spec["default_expert_noise"]
    for row in success_rates(args.seeds, (0.0, noise)):
        print(json.dumps(row), flush=True)
    sps = bench.run("kitchen", args.steps, 0)
    print(json.dumps({"steps_per_second": sps, "steps": args.steps}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
