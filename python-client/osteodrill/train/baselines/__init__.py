"""Baselines a paper can cite: the standard SB3 / sb3-contrib algorithms on both tasks over
seeds, beside the project's references, with rliable's statistics.

    python -m osteodrill baselines run --task FeedControl --algo sac --seeds 0-4
    python -m osteodrill baselines report

:mod:`~osteodrill.train.baselines.runner` trains and evaluates, one JSON line per (algorithm,
seed) in ``docs/results/baselines.jsonl``; :mod:`~osteodrill.train.baselines.report` makes the
page; :mod:`~osteodrill.train.baselines.hyperparams` reads the shipped rl-zoo3 YAML files
(``osteodrill/train/hyperparams/``). Requires the ``baselines`` extra
(``pip install 'osteodrill[baselines]'``: sb3-contrib, rliable, Minari, Optuna, rl-zoo3).
"""
