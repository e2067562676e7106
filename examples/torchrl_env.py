"""osteodrill through TorchRL: GymEnv by id, and GymWrapper over the native vector env.

    python examples/torchrl_env.py

Needs torchrl (`pip install torchrl`).
"""

from __future__ import annotations

import gymnasium
import osteodrill  # noqa: F401  (registers the ids)
from gymnasium.vector import AutoresetMode
from torchrl.envs import GymEnv, GymWrapper
from torchrl.envs.utils import check_env_specs


def main() -> dict:
    # One env by id: TorchRL's specs come from the Gymnasium spaces the server sends.
    env = GymEnv("osteodrill/FeedControl-v3")
    check_env_specs(env)
    single = env.rollout(100, break_when_any_done=False)
    print(
        f"GymEnv: {single.batch_size} steps, observation {tuple(single['observation'].shape[1:])}, "
        f"mean reward {single['next', 'reward'].mean().item():.3f}"
    )
    env.close()
    # A batch in one server session; TorchRL wants same-step autoreset from a vector env.
    envs = GymWrapper(gymnasium.make_vec("osteodrill/Breakthrough-v5", num_envs=16, autoreset_mode=AutoresetMode.SAME_STEP))
    check_env_specs(envs)
    batch = envs.rollout(50, break_when_any_done=False)
    stops = int(batch["action"].argmax(-1).sum().item()) if batch["action"].ndim == 3 else int(batch["action"].sum().item())
    print(f"GymWrapper(make_vec): {batch.batch_size} (envs, steps), random actions pressed stop {stops} times")
    envs.close()
    return {"single": tuple(single.batch_size), "batch": tuple(batch.batch_size)}


if __name__ == "__main__":
    main()
