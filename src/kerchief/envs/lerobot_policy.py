"""A LeRobot pretrained policy, run by the Python that has lerobot, as ``act(observation)``.

lerobot pins other versions of kerchief's libraries, so it lives in its own venv
(``make lerobot-venv``) and the policy runs there: :class:`LeRobotPolicy` starts
``lerobot_server.py`` with that Python and exchanges one observation for one action per
frame through pipes (see :mod:`kerchief.envs.lerobot_server` for the messages). The
Python is ``--lerobot-python``, else ``$KERCHIEF_LEROBOT_PYTHON``, else this Python when
it can import lerobot.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np

from kerchief.datasets.lerobot_format import ACTION_COLUMNS, COLOR_KEY, STATE_COLUMNS, STATE_KEY
from kerchief.errors import ConfigError, KerchiefError

SERVER = Path(__file__).with_name("lerobot_server.py")
PYTHON_ENV = "KERCHIEF_LEROBOT_PYTHON"
SETUP_HINT = (
    "set up lerobot once with `make lerobot-venv` (Python >= 3.12), then pass "
    "--lerobot-python .venv-lerobot/bin/python or set KERCHIEF_LEROBOT_PYTHON"
)


class PolicyError(KerchiefError, RuntimeError):
    """The policy process failed or answered something kerchief cannot use."""


def lerobot_python(explicit: str | None = None) -> str:
    """The Python that runs the policy (see the module docstring); ConfigError with the
    set-up command where there is none."""
    chosen = explicit or os.environ.get(PYTHON_ENV)
    if chosen:
        path = shutil.which(chosen) or chosen
        if not Path(path).is_file():
            raise ConfigError(f"lerobot Python {chosen}: no such program; {SETUP_HINT}")
        return path
    if importlib.util.find_spec("lerobot") is not None:
        return sys.executable
    raise ConfigError(f"no Python with lerobot found; {SETUP_HINT}")


def pretrained_dir(path: str | os.PathLike) -> Path:
    """The ``pretrained_model`` folder of a ``lerobot-train`` output, a checkpoint, or itself."""
    root = Path(path)
    for cand in (root, root / "pretrained_model", root / "checkpoints/last/pretrained_model"):
        if (cand / "config.json").is_file() and (cand / "model.safetensors").is_file():
            return cand
    if not root.exists():
        raise ConfigError(f"--policy {root}: no such folder")
    raise ConfigError(
        f"--policy {root}: no config.json and model.safetensors in it, its pretrained_model/ or "
        "checkpoints/last/pretrained_model/ (give what lerobot-train wrote under --output_dir)"
    )


class LeRobotPolicy:
    """``with LeRobotPolicy(dir) as p: p.reset(); action = p.act(obs)``."""

    def __init__(
        self,
        policy_dir: str | os.PathLike,
        python: str | None = None,
        device: str = "cpu",
        log_path: str | os.PathLike | None = None,
        task: str = "",
    ) -> None:
        self.dir = pretrained_dir(policy_dir)
        self.python = lerobot_python(python)
        self.task = task
        self.log_path = Path(log_path) if log_path else None
        log = open(self.log_path, "wb") if self.log_path else subprocess.DEVNULL  # noqa: SIM115
        env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}
        self._proc = subprocess.Popen(
            [self.python, str(SERVER), str(self.dir), device],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log, env=env,
        )  # fmt: skip
        if log is not subprocess.DEVNULL:
            log.close()
        hello = self._receive()
        if not hello.get("ok"):
            self.close()
            raise ConfigError(
                f"--policy {policy_dir}: lerobot cannot load it ({hello.get('error')})"
            )
        self.kind = str(hello.get("policy"))
        self.input_features = hello.get("input_features", {})
        self.output_features = hello.get("output_features", {})
        self.image_hw = self._check_features(policy_dir)

    @property
    def name(self) -> str:
        """``TYPE:RUN``: the policy type and the lerobot-train output folder it came from."""
        d = self.dir
        if d.name == "pretrained_model" and d.parent.parent.name == "checkpoints":
            d = d.parent.parent.parent  # RUN/checkpoints/STEP/pretrained_model
        return f"{self.kind}:{d.name}"

    def _check_features(self, where) -> tuple[int, int]:
        visual = {k: f["shape"] for k, f in self.input_features.items() if f["type"] == "VISUAL"}
        if set(visual) != {COLOR_KEY}:
            self.close()
            raise ConfigError(
                f"--policy {where}: it takes the cameras {sorted(visual)}; kerchief/Spin-v0 "
                f"gives {COLOR_KEY} only (train on an export without --depth)"
            )
        state = self.input_features.get(STATE_KEY, {}).get("shape")
        action = self.output_features.get("action", {}).get("shape")
        if state != [len(STATE_COLUMNS)] or action != [len(ACTION_COLUMNS)]:
            self.close()
            raise ConfigError(
                f"--policy {where}: state {state} and action {action}; kerchief/Spin-v0 has "
                f"state [{len(STATE_COLUMNS)}] and action [{len(ACTION_COLUMNS)}] (a kerchief export)"
            )
        _, h, w = visual[COLOR_KEY]
        return int(h), int(w)

    # -- pipe -----------------------------------------------------------------------------------
    def _send(self, message: dict, payload: bytes = b"") -> None:
        data = json.dumps(message).encode()
        try:
            self._proc.stdin.write(struct.pack("<I", len(data)) + data + payload)
            self._proc.stdin.flush()
        except (BrokenPipeError, OSError):
            raise PolicyError(self._died()) from None

    def _receive(self) -> dict:
        head = self._proc.stdout.read(4)
        if len(head) < 4:
            raise PolicyError(self._died())
        (n,) = struct.unpack("<I", head)
        return json.loads(self._proc.stdout.read(n))

    def _died(self) -> str:
        code = self._proc.poll()
        where = f"; its log: {self.log_path}" if self.log_path else ""
        return f"the policy process ({self.python}) ended (exit code {code}){where}"

    def _ask(self, message: dict, payload: bytes = b"") -> dict:
        self._send(message, payload)
        answer = self._receive()
        if not answer.get("ok"):
            raise PolicyError(f"the policy failed: {answer.get('error')}")
        return answer

    # -- policy ---------------------------------------------------------------------------------
    def reset(self) -> None:
        self._ask({"op": "reset"})

    def act(self, observation: dict) -> np.ndarray:
        image = np.ascontiguousarray(observation[COLOR_KEY], dtype=np.uint8)
        state = np.asarray(observation[STATE_KEY], dtype=np.float64).tolist()
        answer = self._ask(
            {"op": "act", "state": state, "image_key": COLOR_KEY, "shape": list(image.shape),
             "nbytes": image.nbytes, "task": self.task},
            image.tobytes(),
        )  # fmt: skip
        return np.asarray(answer["action"], dtype=np.float32)

    def close(self) -> None:
        proc = self._proc
        if proc.poll() is None:
            with contextlib.suppress(PolicyError):
                self._send({"op": "close"})
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for stream in (proc.stdin, proc.stdout):
            if stream is not None:
                stream.close()

    def __enter__(self) -> LeRobotPolicy:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
