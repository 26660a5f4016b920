"""`navmem serve` as a process: its address rule, SIGTERM (drain, exit 0), kill -9 (the client raises one
clear error; restarted, a new episode works), and the gymnasium example driving it."""

from __future__ import annotations

import importlib.util
import json
import signal
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from serve_helpers import start_server, tiny_hiermem_checkpoint

from navmem.cli.main import main

pytest.importorskip("fastapi")
ROOT = Path(__file__).resolve().parents[2]
OPEN = {"episode_id": "e", "goals": [{"instruction": "go to the sofa"}], "start_position": (0.0, 0.0, 0.0),
        "camera": {"width": 32, "height": 32}}


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.5", "::"])
def test_a_non_loopback_host_without_a_token_is_refused_with_one_line(host, capsys) -> None:
    assert main(["serve", "--agent", "random", "--host", host]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--host {host} is not a loopback address" in err and "--token-file" in err


def test_a_short_token_and_an_unservable_agent_are_refused(tmp_path, capsys) -> None:
    (tmp_path / "t").write_text("short\n")
    assert main(["serve", "--agent", "random", "--token-file", str(tmp_path / "t")]) == 2
    assert "at least 16 printable characters" in capsys.readouterr().err
    assert main(["serve", "--agent", "oracle", "--port", "0"]) == 2
    assert "cannot be served" in capsys.readouterr().err
    assert main(["bench", "serve", "--clients", "0"]) == 2
    assert "--clients must lie in 1..256" in capsys.readouterr().err


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return tiny_hiermem_checkpoint(tmp_path_factory.mktemp("proc") / "ckpt")


def test_sigterm_answers_the_step_in_flight_and_exits_0(checkpoint) -> None:
    from navmem.client import Client, step_message

    server = start_server("--agent", "hiermem", "--checkpoint", str(checkpoint))
    client = Client(server.url)
    eid = client.open_episode(**OPEN)
    body = json.dumps(step_message(np.zeros((32, 32, 3), np.uint8))).encode()
    with socket.create_connection(("127.0.0.1", server.port), timeout=60) as sock:
        head = (f"POST /v1/episodes/{eid}/step HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                f"Content-Length: {len(body)}\r\n\r\n").encode()
        sock.sendall(head + body[: len(body) // 2])  # the step is in flight: half its body sent
        time.sleep(0.5)
        server.proc.send_signal(signal.SIGTERM)
        time.sleep(0.5)
        sock.sendall(body[len(body) // 2 :])
        reply = b""
        while b"\r\n\r\n" not in reply or not reply.rstrip().endswith(b"}"):
            chunk = sock.recv(65536)
            if not chunk:
                break
            reply += chunk
    assert reply.startswith(b"HTTP/1.1 200"), reply[:200]
    assert json.loads(reply.split(b"\r\n\r\n", 1)[1])["step"] == 0
    assert server.proc.wait(timeout=60) == 0
    assert "stopped" in "".join(server.lines)


def test_kill_9_is_one_clear_error_and_a_restarted_server_serves_a_new_episode(checkpoint) -> None:
    from navmem.client import Client, ServerUnavailable

    frame = np.zeros((32, 32, 3), np.uint8)
    server = start_server("--agent", "hiermem", "--checkpoint", str(checkpoint))
    try:
        example = _example().run(server.url, episodes=1, max_steps=5)  # the gymnasium example, through the client
        assert 1 <= example[0]["steps"] <= 5
        client = Client(server.url)
        eid = client.open_episode(**OPEN)
        assert client.step(eid, frame)["step"] == 0
    finally:
        server.stop(signal.SIGKILL)
    with pytest.raises(ServerUnavailable) as err:
        client.step(eid, frame)
    assert "\n" not in str(err.value) and server.url in str(err.value)
    again = start_server("--agent", "hiermem", "--checkpoint", str(checkpoint), "--port", str(server.port))
    try:
        eid = client.open_episode(**OPEN)  # the same client object, a new episode
        assert client.step(eid, frame)["step"] == 0
    finally:
        assert again.stop() == 0


def _example():
    spec = importlib.util.spec_from_file_location("serve_gym", ROOT / "scripts" / "serve_gym.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
