"""The Gymnasium adapters over the core: the single env and the vector env (:mod:`.gym`),
pipelined stepping (:mod:`.pipeline`), rendering (:mod:`.render`), sessions that survive their
server (:mod:`.resilient`), and Stable-Baselines3's
VecEnv (:mod:`.sb3`, imported on its own: it needs the ``sb3`` extra)."""

from .gym import (
    CONFIG_TABLES,
    TASK_VERSIONS,
    OsteodrillEnv,
    OsteodrillVectorEnv,
    env_id,
    make_breakthrough,
    make_breakthrough_vec,
    make_feed_control,
    make_feed_control_vec,
    merge_config,
    space_from_spec,
)

__all__ = [
    "CONFIG_TABLES",
    "TASK_VERSIONS",
    "OsteodrillEnv",
    "OsteodrillVectorEnv",
    "env_id",
    "make_breakthrough",
    "make_breakthrough_vec",
    "make_feed_control",
    "make_feed_control_vec",
    "merge_config",
    "space_from_spec",
]
