"""What ``evaluate``'s docstring says a policy takes and returns, held to: the batch it is
called with, the shapes it answers, its reset calls, and the error for a wrong answer."""

import numpy as np
import osteodrill
import pytest
from osteodrill import evaluate


class Recording:
    """A policy that records what it is given and answers ``answer(obs)``."""

    def __init__(self, answer):
        self.answer, self.calls, self.resets = answer, [], []

    def reset(self, mask=None):
        self.resets.append(None if mask is None else np.array(mask))

    def __call__(self, obs):
        self.calls.append((obs.shape, obs.dtype))
        return self.answer(obs)


@pytest.mark.parametrize(
    ("task", "width", "answer"),
    [
        ("FeedControl", 22, lambda obs: np.zeros((len(obs), 2), np.float32)),
        ("FeedControl", 22, lambda obs: np.zeros((len(obs), 2)).tolist()),  # other numbers are converted
        ("Breakthrough", 71, lambda obs: np.zeros(len(obs), np.int64)),
    ],
)
def test_a_policy_is_called_with_the_whole_batch_and_answers_every_row(server, task, width, answer):
    policy = Recording(answer)
    ev = evaluate(policy, task=task, seeds=range(6), num_envs=4, server=server)
    assert len(ev.records) == 6
    # N = min(num_envs, len(seeds)) rows on every call, rows whose seeds are done included.
    assert set(policy.calls) == {((4, width), np.dtype(np.float32))}
    assert policy.resets[0] is None
    assert all(m.shape == (4,) and m.dtype == bool and m.any() for m in policy.resets[1:]) and len(policy.resets) > 1


@pytest.mark.parametrize(
    ("task", "answer", "expected"),
    [
        ("FeedControl", lambda obs: np.zeros(len(obs), np.float32), "expected shape (4, 2)"),
        ("Breakthrough", lambda obs: np.zeros((len(obs), 2)), "expected shape (4,)"),
    ],
)
def test_a_wrong_answer_names_the_action_space_and_the_shape_expected(server, task, answer, expected):
    with pytest.raises(osteodrill.InvalidArgumentError, match="does not fit|do not fit") as e:
        evaluate(answer, task=task, seeds=range(4), num_envs=4, server=server)
    assert "the action space" in str(e.value) and str(e.value).endswith(expected), str(e.value)
