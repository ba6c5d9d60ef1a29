"""Serve a LeRobot pretrained policy over stdin/stdout, one action per observation.

Run by the Python that has lerobot (``make lerobot-venv``), never imported by kerchief:
kerchief's venv and lerobot's pin different versions of the same libraries, so
``kerchief eval`` starts ``LEROBOT_PYTHON lerobot_server.py POLICY_DIR`` and talks to it
through pipes. Only the standard library, numpy, torch and lerobot are used here.

Messages both ways: a 4-byte little-endian length, then that many bytes of JSON; a
request may be followed by ``nbytes`` raw bytes (the colour image, H x W x 3 uint8).

* on start the server answers ``{"ok": true, "policy": TYPE, "input_features": {...},
  "output_features": {...}, "device": ...}`` (or ``{"ok": false, "error": ...}``);
* ``{"op": "reset"}`` -> ``{"ok": true}``: the policy's action queue is cleared;
* ``{"op": "act", "state": [...], "image_key": KEY, "shape": [H, W, 3], "nbytes": N,
  "task": TEXT}`` + image -> ``{"ok": true, "action": [...]}``;
* ``{"op": "close"}`` ends it.

The observation goes through the policy's own saved pre-processor (normalisation) and the
action through its post-processor, as ``lerobot-eval`` does.
"""

from __future__ import annotations

import json
import os
import struct
import sys
import traceback


def _read_exact(stream, n: int) -> bytes:
    out = bytearray()
    while len(out) < n:
        chunk = stream.read(n - len(out))
        if not chunk:
            raise EOFError("kerchief closed the pipe")
        out += chunk
    return bytes(out)


def _receive(stream) -> dict:
    (n,) = struct.unpack("<I", _read_exact(stream, 4))
    return json.loads(_read_exact(stream, n))


def _send(stream, message: dict) -> None:
    data = json.dumps(message).encode()
    stream.write(struct.pack("<I", len(data)) + data)
    stream.flush()


def _features(features) -> dict:
    return {k: {"type": str(getattr(f.type, "name", f.type)), "shape": list(f.shape)}
            for k, f in (features or {}).items()}  # fmt: skip


def load(policy_dir: str, device: str):
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    config = PreTrainedConfig.from_pretrained(policy_dir)
    config.device = device
    policy = get_policy_class(config.type).from_pretrained(policy_dir, config=config)
    policy.eval()
    pre, post = make_pre_post_processors(
        config,
        pretrained_path=policy_dir,
        preprocessor_overrides={"device_processor": {"device": device}},
    )
    return config, policy, pre, post


def serve(policy_dir: str, device: str, inp, out) -> None:
    import numpy as np
    import torch

    try:
        config, policy, pre, post = load(policy_dir, device)
    except Exception as exc:  # noqa: BLE001 - reported to kerchief, which says what to do
        _send(out, {"ok": False, "error": f"{type(exc).__name__}: {exc}"})
        return
    _send(out, {
        "ok": True, "policy": config.type, "device": device,
        "input_features": _features(config.input_features),
        "output_features": _features(config.output_features),
    })  # fmt: skip
    while True:
        try:
            msg = _receive(inp)
        except EOFError:
            return
        op = msg.get("op")
        if op == "close":
            return
        try:
            if op == "reset":
                policy.reset()
                _send(out, {"ok": True})
                continue
            if op != "act":
                raise ValueError(f"unknown op {op!r}")
            h, w, c = msg["shape"]
            image = np.frombuffer(_read_exact(inp, int(msg["nbytes"])), np.uint8).reshape(h, w, c)
            img = torch.from_numpy(image.copy()).permute(2, 0, 1).float().div(255).unsqueeze(0)
            state = torch.tensor([msg["state"]], dtype=torch.float32)
            batch = {msg["image_key"]: img, "observation.state": state, "task": [msg["task"]]}
            with torch.inference_mode():
                action = post(policy.select_action(pre(batch)))
            _send(out, {"ok": True, "action": action.reshape(-1).cpu().double().tolist()})
        except Exception as exc:  # noqa: BLE001
            _send(out, {"ok": False, "error": f"{type(exc).__name__}: {exc}",
                        "trace": traceback.format_exc()[-2000:]})  # fmt: skip


def main(argv: list[str]) -> int:
    if len(argv) not in (2, 3):
        print("usage: lerobot_server.py POLICY_DIR [DEVICE]", file=sys.stderr)
        return 2
    # the protocol owns stdout: anything a library prints goes to stderr instead
    out = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    serve(argv[1], argv[2] if len(argv) == 3 else "cpu", sys.stdin.buffer, out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
