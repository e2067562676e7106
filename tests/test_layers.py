"""The package in floors (python-client/osteodrill/: core → envs → eval → cluster → train →
cli, checked by import-linter in the test command): the public names and the import paths
the README and the examples use keep working, the modules that moved are the same objects
under their old names, and the core trusts no ``ray`` it did not import itself."""

import importlib
import os
import pathlib
import subprocess
import sys
import textwrap

import osteodrill
import pytest

PUBLIC = {
    "PROTOCOL_VERSION",
    "TASK_VERSIONS",
    "Client",
    "Session",
    "StepResult",
    "OsteodrillEnv",
    "OsteodrillVectorEnv",
    "Server",
    "grpc_channel",
    "evaluate",
    "Evaluation",
    "find_server_binary",
    "connect",
    "OsteodrillError",
    "InvalidArgumentError",
    "SessionNotFoundError",
    "ResourceExhaustedError",
    "FailedPreconditionError",
    "VersionMismatchError",
    "ServerUnavailableError",
    "ServerNotFoundError",
    "SessionClosedError",
    "UnauthenticatedError",
}

#: (module, attribute) pairs the README, the examples and the docs import; old flat paths among them.
IMPORTED = [
    ("osteodrill.sb3", "OsteodrillVecEnv"),
    ("osteodrill.detectors", "benchmark"),
    ("osteodrill.detectors", "BUILTIN"),
    ("osteodrill.baselines", "THRUST"),
    ("osteodrill.baselines", "feed_action"),
    ("osteodrill.baselines", "trigger_action"),
    ("osteodrill.baselines", "ConstantFeedBaseline"),
    ("osteodrill.supervised", "load"),
    ("osteodrill.datasets", "build"),
    ("osteodrill.cluster", "init"),
    ("osteodrill.cluster", "start_node_servers"),
    ("osteodrill.cluster", "node_servers"),
    ("osteodrill.evaluation", "evaluate"),
    ("osteodrill.validation", "validate"),
    ("osteodrill.training", "train"),
    ("osteodrill.training", "HELD_OUT_SEED"),
    ("osteodrill.client", "Client"),
    ("osteodrill.server", "Server"),
    ("osteodrill.errors", "OsteodrillError"),
    ("osteodrill.envs", "OsteodrillVectorEnv"),
    ("osteodrill.__main__", "main"),
]


def test_the_public_names_are_there_and_unchanged():
    assert set(osteodrill.__all__) == PUBLIC
    for name in PUBLIC:
        assert getattr(osteodrill, name) is not None


@pytest.mark.parametrize(("module", "name"), IMPORTED)
def test_the_documented_import_paths_still_work(module, name):
    pytest.importorskip("stable_baselines3") if module in ("osteodrill.sb3", "osteodrill.training") else None
    pytest.importorskip("torch") if module == "osteodrill.supervised" else None
    assert hasattr(importlib.import_module(module), name)


def test_a_moved_module_is_the_same_object_under_its_old_name():
    import osteodrill.core.server
    import osteodrill.server
    from osteodrill import detectors

    assert osteodrill.server is osteodrill.core.server
    assert detectors is importlib.import_module("osteodrill.eval.detectors")
    assert osteodrill.client is importlib.import_module("osteodrill.core.client")  # attribute access, as before
    with pytest.raises(AttributeError):
        osteodrill.no_such_module  # noqa: B018


def test_every_gymnasium_id_makes_its_env_from_the_new_path():
    import gymnasium

    for task, version in osteodrill.TASK_VERSIONS.items():
        spec = gymnasium.spec(f"osteodrill/{task}-v{version}")
        assert spec.entry_point.startswith("osteodrill.envs.gym:"), spec.entry_point


# The report, reproduced: a working directory with a folder named ``ray`` (Ray's session
# folder in the temp directory), a library that probes for Ray and so imports that folder as a
# namespace package (TorchRL does), and Ray not installed. Python makes the namespace package
# exactly as below (PathFinder on the working directory); Ray being installed in this venv is
# why it is made by hand here rather than by ``import ray``. The wheel smoke test does it with
# ``import ray`` in a venv without Ray.
NAMESPACE_RAY = textwrap.dedent("""
    import importlib.machinery, importlib.util, os, sys
    spec = importlib.machinery.PathFinder.find_spec("ray", [os.getcwd()])
    assert spec.origin in (None, "namespace") and spec.submodule_search_locations, spec
    sys.modules["ray"] = importlib.util.module_from_spec(spec)
    assert getattr(sys.modules["ray"], "__file__", None) is None and not hasattr(sys.modules["ray"], "is_initialized")
""")


def _run_beside_a_ray_folder(tmp_path, code: str, *args):
    (tmp_path / "ray").mkdir()
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    return subprocess.run(
        [sys.executable, "-c", NAMESPACE_RAY + textwrap.dedent(code), *args],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_a_ray_folder_in_the_working_directory_is_not_ray(tmp_path):
    r = _run_beside_a_ray_folder(
        tmp_path,
        """
        import gymnasium, numpy as np, osteodrill
        from gymnasium.vector import AutoresetMode
        envs = gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=16, autoreset_mode=AutoresetMode.SAME_STEP)
        try:
            from torchrl.envs import GymWrapper
        except ImportError:
            obs, _ = envs.reset(seed=0)
            envs.step(np.zeros((16, 2), np.float32))
            print("vector env ok")
        else:
            wrapped = GymWrapper(envs)
            wrapped.rollout(3)
            print("torchrl ok")
        envs.close()
        try:
            osteodrill.evaluate(lambda obs: np.zeros((len(obs), 2), np.float32), seeds=range(2), num_envs=2, ray=True)
        except ModuleNotFoundError as e:
            assert e.name == "ray", e
            print("ray=True: not Ray")
    """,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.splitlines()[-1] == "ray=True: not Ray" and "ok" in r.stdout, r.stdout


def test_the_cli_says_ray_is_missing_beside_a_ray_folder(tmp_path):
    r = _run_beside_a_ray_folder(
        tmp_path,
        """
        import runpy, sys
        sys.argv = ["osteodrill", "evaluate", "constant_feed", "--episodes", "2", "--ray"]
        runpy.run_module("osteodrill", run_name="__main__")
    """,
    )
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "pip install 'osteodrill[ray]'" in lines[0], r.stdout + r.stderr


def test_the_layers_contract_holds():
    lint = pathlib.Path(sys.executable).parent / "lint-imports"
    if not lint.exists():
        pytest.skip("import-linter is not installed (the test extra has it)")
    r = subprocess.run(
        [lint, "--config", "pyproject.toml"],
        cwd=pathlib.Path(osteodrill.__file__).parent.parent,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0 and "2 kept, 0 broken" in r.stdout, r.stdout + r.stderr
