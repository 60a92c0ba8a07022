"""The worker over a real subprocess and pipes, as the Rust bridge runs it."""

import json
import os
import subprocess
import sys
import unittest

PYTHON_DIR = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def start(env="blocks", seed=0):
    environ = dict(os.environ, PYTHONPATH=PYTHON_DIR)
    return subprocess.Popen(
        [sys.executable, "-m", "pato_sim.worker", "--env", env, "--seed", str(seed)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, env=environ, cwd=PYTHON_DIR,
    )


class Worker(unittest.TestCase):
    def setUp(self):
        self.proc = start()

    def tearDown(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        self.proc.stdout.close()
        self.proc.stderr.close()
        if self.proc.stdin and not self.proc.stdin.closed:
            try:
                self.proc.stdin.close()
            except BrokenPipeError:
                pass

    def send_raw(self, line):
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        answer = self.proc.stdout.readline()
        self.assertTrue(answer.endswith("\n"), f"no answer to {line!r}")
        return json.loads(answer)

    def send(self, msg):
        return self.send_raw(json.dumps(msg))

    def assert_error(self, answer, *words):
        self.assertEqual(answer["type"], "error", answer)
        for w in words:
            self.assertIn(w, answer["message"])

    def test_session(self):
        hello = self.send({"type": "hello", "protocol": 1})
        self.assertEqual(hello["type"], "hello")
        self.assertEqual(hello["protocol"], 1)
        spec = hello["spec"]
        for key in ("name", "observation_size", "observation_slices", "observation_names",
                    "action_size", "action_low", "action_high", "action_names", "control_hz",
                    "max_episode_steps", "tasks", "subtasks", "default_expert_noise"):
            self.assertIn(key, spec)

        t = self.send({"type": "reset", "seed": 3, "task": "stack_left", "perturb": False})
        self.assertEqual(t["type"], "transition")
        self.assertEqual(len(t["observation"]), spec["observation_size"])
        self.assertEqual(t["step"], 0)
        self.assertEqual((t["subtask"], t["decision_point"], t["unseen"], t["achieved"],
                          t["success"], t["done"]), ("reach", False, False, None, False, False))

        for _ in range(5):
            a = self.send({"type": "expert_action", "task": "stack_left", "noise": 0.1})
            self.assertEqual(a["type"], "action")
            self.assertEqual(len(a["action"]), spec["action_size"])
            t = self.send({"type": "step", "action": a["action"]})
        self.assertEqual(t["step"], 5)

        state = self.send({"type": "get_state"})
        self.assertEqual(state["type"], "state")
        ref = []
        for _ in range(10):
            a = self.send({"type": "expert_action", "task": "stack_left", "noise": 0.1})
            ref.append(self.send({"type": "step", "action": a["action"]}))
        back = self.send({"type": "set_state", "state": state["state"]})
        self.assertEqual(back["type"], "transition")
        self.assertEqual(back, t)
        for r in ref:
            a = self.send({"type": "expert_action", "task": "stack_left", "noise": 0.1})
            self.assertEqual(self.send({"type": "step", "action": a["action"]}), r)

        # Run the episode to the end; floats survive the JSON round trip.
        t = self.send({"type": "reset", "seed": 4, "task": "stack_right"})
        while not t["done"]:
            a = self.send({"type": "expert_action", "task": "stack_right", "noise": 0.0})
            t = self.send({"type": "step", "action": a["action"]})
        self.assertTrue(t["success"])
        self.assertEqual(t["achieved"], "stack_right")

        t = self.send({"type": "reset", "seed": None, "task": None, "perturb": True})
        self.assertTrue(t["unseen"])
        t = self.send({"type": "reset"})  # seed and task may be omitted
        self.assertFalse(t["unseen"])

        self.assertEqual(self.send({"type": "close"}), {"type": "closed"})
        self.assertEqual(self.proc.wait(timeout=10), 0)

    def test_errors_keep_the_worker_running(self):
        cases = [
            ('{"type":"step","action":[0,0,1]}', ["action", "3", "4"]),
            ('{"type":"step","action":[0,0,0,0,0]}', ["action", "5"]),
            ('{"type":"step","action":[0,0,NaN,1]}', ["NaN"]),
            ('{"type":"step","action":[0,0,Infinity,1]}', ["Infinity"]),
            ('{"type":"step","action":[0,0,1e999,1]}', ["finite"]),
            ('{"type":"step","action":[0,null,0,1]}', ["action[1]"]),
            ('{"type":"step","action":[0,"x",0,1]}', ["action[1]"]),
            ('{"type":"step","action":[0,true,0,1]}', ["action[1]"]),
            ('{"type":"step","action":"fast"}', ["action"]),
            ('{"type":"step"}', ["missing", "action"]),
            ('{"type":"expert_action","task":"stack_up","noise":0.1}', ["unknown task", "stack_up"]),
            ('{"type":"expert_action","task":"stack_left","noise":-1}', ["noise"]),
            ('{"type":"expert_action","noise":0.1}', ["missing", "task"]),
            ('{"type":"expert_action","task":"stack_left"}', ["missing", "noise"]),
            ('{"type":"reset","seed":1,"task":"stack_up"}', ["unknown task"]),
            ('{"type":"reset","seed":-1}', ["seed"]),
            ('{"type":"reset","seed":1.5}', ["seed"]),
            ('{"type":"reset","perturb":"yes"}', ["perturb"]),
            ('{"type":"set_state","state":{"version":1}}', ["set_state", "invalid state"]),
            ('{"type":"set_state","state":[]}', ["state"]),
            ('{"type":"set_state"}', ["missing", "state"]),
            ('{"type":"hello","protocol":2}', ["protocol"]),
            ('{"type":"hello"}', ["missing", "protocol"]),
            ('{"type":"dance"}', ["unknown message type", "dance"]),
            ('{"type":7}', ["unknown message type"]),
            ('{"action":[0,0,0,0]}', ["type"]),
            ('[1,2]', ["object"]),
            ('{"type":"step", "action":', ["malformed JSON"]),
            ('not json at all', ["malformed JSON"]),
        ]
        for line, words in cases:
            with self.subTest(line=line):
                self.assert_error(self.send_raw(line), *words)
        # Still alive and serving.
        t = self.send({"type": "step", "action": [0.0, 0.0, 0.0, -1.0]})
        self.assertEqual(t["type"], "transition")

    def test_invalid_utf8(self):
        proc = self.proc
        proc.stdin.buffer.write(b'{"type":"\xff\xfe"}\n')
        proc.stdin.flush()
        self.assert_error(json.loads(proc.stdout.readline()))

    def test_eof_exits(self):
        self.send({"type": "hello", "protocol": 1})
        self.proc.stdin.close()
        self.assertEqual(self.proc.wait(timeout=10), 0)
        self.assertEqual(self.proc.stdout.read(), "")

    def test_stdout_only_protocol_lines(self):
        out, err = self.proc.communicate(
            '{"type":"hello","protocol":1}\n\n{"type":"bogus"}\n{"type":"close"}\n', timeout=30)
        lines = out.splitlines()
        self.assertEqual([json.loads(l)["type"] for l in lines], ["hello", "error", "closed"])
        self.assertIn("serving", err)


class Startup(unittest.TestCase):
    def test_unknown_env(self):
        proc = start(env="nope")
        out, err = proc.communicate("", timeout=30)
        self.assertEqual(proc.returncode, 2)
        self.assertEqual(out, "")
        self.assertIn("unknown environment", err)
        self.assertIn("blocks", err)


    def test_an_unknown_lie_is_refused_at_start(self):
        environ = dict(os.environ, PYTHONPATH=PYTHON_DIR, PATO_SIM_LIE="0:3:fib")
        proc = subprocess.run([sys.executable, "-m", "pato_sim.worker", "--env", "blocks"],
                              input="", capture_output=True, text=True, env=environ, cwd=PYTHON_DIR, timeout=60)
        self.assertEqual(proc.returncode, 2)
        self.assertIn("unknown lie 'fib'", proc.stderr)
        self.assertIn("stale", proc.stderr)


class Bench(unittest.TestCase):
    def test_bench_prints_one_json_line(self):
        out = subprocess.run(
            [sys.executable, "-m", "pato_sim.bench", "--env", "blocks", "--steps", "50",
             "--seed", "0"],
            capture_output=True, text=True, timeout=60, cwd=PYTHON_DIR,
            env=dict(os.environ, PYTHONPATH=PYTHON_DIR), check=True,
        ).stdout
        lines = out.splitlines()
        self.assertEqual(len(lines), 1)
        result = json.loads(lines[0])
        self.assertEqual(result["steps"], 50)
        self.assertGreater(result["steps_per_second"], 0)


if __name__ == "__main__":
    unittest.main()
