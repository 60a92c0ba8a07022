"""The protocol loop: `python -m pato_sim.worker --env NAME --seed S`, or with
`--factory package.module:callable [--options JSON]` an environment from any importable package
(NAME then only names it in logs; see `pato_sim.registry` for the interface it must have).

Reads one JSON request per line on stdin, writes exactly one JSON answer per line on stdout
(flushed), logs to stderr. Exits 0 on end of stdin or after answering `close`; exits 2 for an
unknown --env or a factory that cannot build an environment. A request it cannot serve gets an `error` answer and the loop goes on.

The environment is reset once at start-up (with --seed), so every request is valid from the
first line; a `reset` with a null seed continues the generator seeded by --seed. Stepping after
`done` is allowed (the episode just keeps going, `done` stays whatever the state says).
"""

import argparse
import json
import os
import sys
import time
import traceback
from typing import Any, TextIO

from pato_sim import protocol, registry
from pato_sim.env import NonFiniteState
from pato_sim.protocol import ProtocolError


def log(*args: object) -> None:
    print("pato_sim.worker:", *args, file=sys.stderr, flush=True)


def hang_at_step(seed: int) -> int | None:
    """For tests of hung workers: `PATO_SIM_HANG=SEED:STEP` makes the worker started with --seed
    SEED stop answering at its STEP-th `step` request (counted from 1); None otherwise."""
    value = os.environ.get("PATO_SIM_HANG")
    if not value:
        return None
    hang_seed, step = value.split(":")
    return int(step) if int(hang_seed) == seed else None


def nonfinite_at_step(seed: int) -> tuple[int, float] | None:
    """For tests of blown-up simulations: `PATO_SIM_NONFINITE=SEED:STEP[:VALUE]` makes the worker
    started with --seed SEED put VALUE (default nan; e.g. 1e39, finite here but beyond a client's
    float32) into the observation its STEP-th `step` request (counted from 1) returns. (step,
    value) or None."""
    value = os.environ.get("PATO_SIM_NONFINITE")
    if not value:
        return None
    parts = value.split(":")
    if int(parts[0]) != seed:
        return None
    return int(parts[1]), float(parts[2]) if len(parts) > 2 else float("nan")


# The ways `PATO_SIM_LIE` makes a worker lie in one answer.
LIES = ("short_observation", "unknown_subtask", "expert_size", "stale", "exit_mid_reply")


def lie_at_step(seed: int) -> tuple[int, str] | None:
    """For tests of workers that lie mid-session: `PATO_SIM_LIE=SEED:STEP:KIND` makes the worker
    started with --seed SEED answer its STEP-th `step` request (counted from 1) wrongly, in one of
    the ways of LIES: an observation one value short, a subtask no spec names, an expert action
    one value long, the answer to the request before (a stale reply), or half an answer and then
    an exit. (step, kind) or None."""
    value = os.environ.get("PATO_SIM_LIE")
    if not value:
        return None
    lie_seed, step, kind = value.split(":")
    if kind not in LIES:
        raise ValueError(f"PATO_SIM_LIE: unknown lie {kind!r}; one of {', '.join(LIES)}")
    return (int(step), kind) if int(lie_seed) == seed else None


class ExitMidReply(Exception):
    """Raised to `serve` to write half of the answer it carries and exit."""

    def __init__(self, message: dict):
        super().__init__("exit mid-reply")
        self.message = message


class Worker:
    def __init__(self, env: Any, hang_at: int | None = None,
                 nonfinite_at: tuple[int, float] | None = None,
                 lie_at: tuple[int, str] | None = None, with_pose: bool = False):
        self.env = env
        self.with_pose = with_pose
        self.closed = False
        self.hang_at = hang_at
        self.nonfinite_at = nonfinite_at
        self.lie_at = lie_at
        self.steps = 0
        self.last_step_answer: dict | None = None

    def handle(self, line: str) -> dict:
        """Answers one request line; never raises, but for the ExitMidReply a test asked for."""
        try:
            req = protocol.parse_request(line)
            return self._dispatch(req)
        except ExitMidReply:
            raise
        except (ProtocolError, NonFiniteState) as e:
            return protocol.error_message(str(e))
        except Exception as e:  # keep serving: a bug in one request must not kill the bridge
            log("internal error:\n" + traceback.format_exc())
            return protocol.error_message(f"internal error: {type(e).__name__}: {e}")

    def _dispatch(self, req):
        env = self.env
        if isinstance(req, protocol.Hello):
            return protocol.hello_message(env.spec, getattr(env, "views", None))
        if isinstance(req, protocol.Reset):
            protocol.validate_task(req.task, env.tasks, "reset", allow_none=True)
            if req.expert is not None:
                protocol.validate_task(req.expert.task, env.tasks, "reset: expert", allow_none=False)
            return self._with_expert(env.reset(req.seed, req.task, req.perturb), req.expert)
        if isinstance(req, protocol.Step):
            self.steps += 1
            if self.steps == self.hang_at:
                log(f"hanging at step {self.steps} (PATO_SIM_HANG)")
                while True:
                    time.sleep(3600)
            if self.nonfinite_at is not None and self.steps == self.nonfinite_at[0]:
                log(f"a non-finite observation at step request {self.steps} (PATO_SIM_NONFINITE)")
                env.inject_nonfinite = self.nonfinite_at[1]
            action = protocol.validate_action(req.action, env.action_size)
            if req.expert is not None:
                protocol.validate_task(req.expert.task, env.tasks, "step: expert", allow_none=False)
            answer = self._with_expert(env.step(action), req.expert)
            if self.lie_at is not None and self.steps == self.lie_at[0]:
                answer = self._lie(answer, self.lie_at[1])
            self.last_step_answer = answer
            return answer
        if isinstance(req, protocol.ExpertAction):
            protocol.validate_task(req.task, env.tasks, "expert_action", allow_none=False)
            return protocol.action_message(self._expert_action(req.task, req.noise))
        if isinstance(req, protocol.GetState):
            return protocol.state_message(env.get_state())
        if isinstance(req, protocol.SetState):
            try:
                t = env.set_state(req.state)
            except ValueError as e:
                raise ProtocolError(f"set_state: {e}") from None
            return protocol.transition_message(t)
        if isinstance(req, protocol.Render):
            views = getattr(env, "views", {"cameras": [], "pose_size": 0})
            if req.pose is not None and len(req.pose) != views["pose_size"]:
                raise ProtocolError(f"render: 'pose' has {len(req.pose)} values, expected {views['pose_size']}")
            unknown = [c for c in req.cameras if c not in views["cameras"]]
            if unknown:
                raise ProtocolError(f"render: no camera {unknown[0]!r}; this environment has {views['cameras']}")
            start = time.perf_counter()
            try:
                frames = env.render(req.cameras, req.width, req.height, req.pose)
            except RuntimeError as e:  # no OpenGL backend in this process
                raise ProtocolError(f"render: {e}") from None
            return protocol.frames_message(frames, time.perf_counter() - start)
        if isinstance(req, protocol.EncodeVideo):
            views = getattr(env, "views", {"cameras": [], "pose_size": 0})
            if req.camera not in views["cameras"]:
                raise ProtocolError(f"encode_video: no camera {req.camera!r}; this environment has {views['cameras']}")
            wrong = next((i for i, p in enumerate(req.poses) if len(p) != views["pose_size"]), None)
            if wrong is not None:
                raise ProtocolError(f"encode_video: poses[{wrong}] has {len(req.poses[wrong])} values, expected {views['pose_size']}")
            try:
                video = env.encode_video(req.camera, req.width, req.height, req.fps, req.poses, req.path)
            except ImportError as e:
                raise ProtocolError(f"encode_video: {e} (the video encoder, PyAV, is in the simulator's requirements)") from None
            except RuntimeError as e:  # no OpenGL backend in this process
                raise ProtocolError(f"encode_video: {e}") from None
            return protocol.video_message(video)
        if isinstance(req, protocol.Close):
            self.closed = True
            return protocol.closed_message()
        raise ProtocolError(f"unhandled request {type(req).__name__}")

    def _lie(self, answer: dict, kind: str) -> dict:
        log(f"lying at step request {self.steps}: {kind} (PATO_SIM_LIE)")
        if kind == "short_observation":
            return {**answer, "observation": answer["observation"][:-1]}
        if kind == "unknown_subtask":
            return {**answer, "subtask": "no_such_subtask"}
        if kind == "expert_size":
            return {**answer, "expert_action": list(answer.get("expert_action") or []) + [0.0]}
        if kind == "stale":
            return self.last_step_answer if self.last_step_answer is not None else answer
        raise ExitMidReply(answer)

    def _with_expert(self, transition, expert):
        """The transition, plus the expert's action in its state when one was asked for, and
        the pose when the worker was started with --with-pose."""
        message = protocol.transition_message(transition)
        if self.with_pose and hasattr(self.env, "pose"):
            message["pose"] = self.env.pose()
        if expert is not None:
            message["expert_action"] = self._expert_action(expert.task, expert.noise)
        return message

    def _expert_action(self, task, noise):
        """The expert's action; an environment without one (a factory's) says so as a refusal."""
        try:
            return self.env.expert_action(task, noise)
        except ValueError as e:
            raise ProtocolError(f"expert_action: {e}") from None


def serve(env: Any, stdin: TextIO, stdout: TextIO, hang_at: int | None = None,
          nonfinite_at: tuple[int, float] | None = None,
          lie_at: tuple[int, str] | None = None, with_pose: bool = False) -> None:
    worker = Worker(env, hang_at, nonfinite_at, lie_at, with_pose)
    for raw in stdin:
        if not raw.strip():
            continue  # blank lines are not requests; answering them would desync the client
        try:
            answer = worker.handle(raw)
        except ExitMidReply as e:
            line = protocol.encode(e.message)
            stdout.write(line[: len(line) // 2])
            stdout.flush()
            os._exit(3)
        try:
            line = protocol.encode(answer)
        except ValueError as e:  # e.g. a non-finite float slipped into an answer
            line = protocol.encode(protocol.error_message(f"cannot encode answer: {e}"))
        stdout.write(line)
        stdout.flush()
        if worker.closed:
            break


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pato_sim.worker", description=__doc__.split("\n")[0])
    parser.add_argument("--env", required=True, help=f"one of {registry.names()}, or the name of a --factory environment")
    parser.add_argument("--factory", help="package.module:callable building the environment (called with seed= and the options)")
    parser.add_argument("--options", default="{}", help="the factory's keyword arguments as a JSON object")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--with-pose", action="store_true", help="every transition also carries the joint positions (`pose`), for a renderer elsewhere")
    args = parser.parse_args(argv)
    if args.factory is None and args.env not in registry.names():
        log(f"unknown environment {args.env!r}; available: {', '.join(registry.names())}")
        return 2
    if args.seed < 0:
        log("--seed must be non-negative")
        return 2
    try:
        options = json.loads(args.options)
    except json.JSONDecodeError as e:
        log(f"--options is not JSON: {e}")
        return 2
    try:
        if args.factory is None:
            env = registry.make(args.env, args.seed)
        else:
            env = registry.load(args.factory, args.seed, options)
    except registry.FactoryError as e:
        log(f"environment {args.env!r}: {e}")
        return 2
    # Lines in, lines out; errors="replace" turns invalid UTF-8 into a malformed-JSON error
    # answer instead of an exception in the loop.
    try:
        lie_at = lie_at_step(args.seed)
    except ValueError as e:
        log(str(e))
        return 2
    stdin = open(sys.stdin.fileno(), "r", encoding="utf-8", errors="replace", closefd=False)
    log(f"serving '{args.env}' (seed {args.seed}, protocol {protocol.PROTOCOL_VERSION})")
    try:
        serve(env, stdin, sys.stdout, hang_at_step(args.seed), nonfinite_at_step(args.seed), lie_at, args.with_pose)
    except BrokenPipeError:
        pass  # the owner went away while we were answering
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
