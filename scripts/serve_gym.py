"""Drive `navmem/MoveTo-v0` with an agent served by `navmem serve`, through `navmem.client`.

    navmem serve --agent hiermem --checkpoint runs/hm/checkpoints/latest --port 8000 &
    python scripts/serve_gym.py --url http://127.0.0.1:8000 --episodes 3

The environment stands for the robot: each step its observation (frame, depth, pose) goes to the
server and the server's action comes back. Prints one JSON line per episode.
"""

from __future__ import annotations

import argparse
import json

import gymnasium

import navmem.envs  # noqa: F401  (registers the navmem/ ids)
from navmem.client import Client


def run(url: str, episodes: int, token: str | None = None, size: int = 32, max_steps: int = 100) -> list[dict]:
    """Play `episodes` episodes of the val_unseen house 4 against the server; one summary each."""
    env = gymnasium.make("navmem/MoveTo-v0", houses="4:5", split="val_unseen", per_house=episodes, width=size,
                         height=size, max_steps=max_steps)  # fmt: skip
    client = Client(url, token)
    needs = client.agent()["needs"]
    out = []
    for index in range(episodes):
        obs, info = env.reset(options={"episode_index": index})
        episode = env.unwrapped.episode
        eid = client.open_episode(episode_id=episode.episode_id, instruction=episode.instruction,
                                  goals=[{"instruction": g.instruction, "radius": g.radius} for g in episode.goals],
                                  start_position=episode.start_position, camera={"width": size, "height": size})
        done, steps, reward = False, 0, 0.0
        while not done:
            reply = client.step(eid, obs["rgb"], depth=obs["depth"] if "depth" in needs else None,
                                pose=(obs["position"].tolist(), float(obs["heading"][0])) if "pose" in needs else None,
                                instruction=obs["instruction"], subgoal=info["subgoal"], collided=info.get("collided", False))
            obs, r, terminated, truncated, info = env.step(reply["action"])
            done, steps, reward = terminated or truncated, steps + 1, reward + r
        client.close_episode(eid)
        out.append({"episode_id": episode.episode_id, "steps": steps, "success": bool(info["success"]),
                    "reward": round(reward, 4)})  # fmt: skip
        print(json.dumps(out[-1]), flush=True)
    env.close()
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--token-file", default=None)
    parser.add_argument("--max-steps", type=int, default=100)
    args = parser.parse_args()
    token = open(args.token_file).read().strip() if args.token_file else None
    run(args.url, args.episodes, token, max_steps=args.max_steps)
