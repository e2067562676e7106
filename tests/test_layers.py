"""The package in floors (python-client/osteodrill/: core → envs → eval → cluster → train →
cli, checked by import-linter in the test command): the public names and the import paths
the README and the examples use work, the modules that moved are the same objects under
their old names (which warn once that they moved, and which no code of the project uses), and
the core trusts no ``ray`` it did not import itself."""

import ast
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
    "Connection",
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

#: (module, attribute) pairs the README, the examples and the docs import: the layered paths.
IMPORTED = [
    ("osteodrill.envs.sb3", "OsteodrillVecEnv"),
    ("osteodrill.eval.detectors", "benchmark"),
    ("osteodrill.eval.detectors", "BUILTIN"),
    ("osteodrill.eval.baselines", "THRUST"),
    ("osteodrill.eval.baselines", "feed_action"),
    ("osteodrill.eval.baselines", "trigger_action"),
    ("osteodrill.eval.baselines", "ConstantFeedBaseline"),
    ("osteodrill.train.supervised", "load"),
    ("osteodrill.eval.datasets", "build"),
    ("osteodrill.cluster", "init"),
    ("osteodrill.cluster", "start_node_servers"),
    ("osteodrill.cluster", "node_servers"),
    ("osteodrill.eval.evaluation", "evaluate"),
    ("osteodrill.eval.validation", "validate"),
    ("osteodrill.train.sb3", "train"),
    ("osteodrill.train.sb3", "HELD_OUT_SEED"),
    ("osteodrill.core.client", "Client"),
    ("osteodrill.core.server", "Server"),
    ("osteodrill.core.errors", "OsteodrillError"),
    ("osteodrill.core", "Connection"),
    ("osteodrill.envs", "OsteodrillVectorEnv"),
    ("osteodrill.__main__", "main"),
]


#: Where the names of ``osteodrill.core.client`` went when it was split by job; each still
#: imports from the client, as the same object.
SPLIT = {
    "codecs": ["decode", "encode_f32", "config_toml"],
    "results": ["LazyInfo", "StepResult"],
    "session": ["PROTOCOL_VERSION", "ACTORS", "run_timeout", "step_timeout", "Session", "Pending"],
    "snapshots": ["SNAPSHOT_CHUNK_ENVS", "snapshot_envs", "restore_envs"],
}


def test_the_split_clients_names_still_import_from_the_client():
    client = importlib.import_module("osteodrill.core.client")
    for module, names in SPLIT.items():
        home = importlib.import_module(f"osteodrill.core.{module}")
        for name in names:
            assert getattr(client, name) is getattr(home, name), (module, name)
    for name in ("Client", "DATA_PLANES", "AUTORESET_MODES"):
        assert hasattr(client, name)


def test_the_public_names_are_there_and_unchanged():
    assert set(osteodrill.__all__) == PUBLIC
    for name in PUBLIC:
        assert getattr(osteodrill, name) is not None


@pytest.mark.parametrize(("module", "name"), IMPORTED)
def test_the_documented_import_paths_work(module, name):
    pytest.importorskip("stable_baselines3") if module in ("osteodrill.envs.sb3", "osteodrill.train.sb3") else None
    pytest.importorskip("torch") if module == "osteodrill.train.supervised" else None
    assert hasattr(importlib.import_module(module), name)


# Every old flat name in a fresh process (a name warns once per process): each way of reaching
# it gives the moved module itself, with one DeprecationWarning that names the new path and
# blames the line of the user's code that imported it.
OLD_NAMES = textwrap.dedent("""
    import importlib, sys, warnings
    import osteodrill

    def imported(name, how):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            if how == "import":
                exec(f"import osteodrill.{name}", {})
                module = sys.modules[f"osteodrill.{name}"]
            elif how == "from":
                module = {}
                exec(f"from osteodrill import {name} as m", module)
                module = module["m"]
            else:
                module = getattr(osteodrill, name)
        return module, [w for w in caught if issubclass(w.category, DeprecationWarning) and "moved to" in str(w.message)]

    for i, (name, new) in enumerate(sorted(osteodrill.MOVED.items())):
        how = ("import", "from", "attribute")[i % 3]
        module, warned = imported(name, how)
        target = importlib.import_module(f"osteodrill.{new}")
        assert module is target, (name, how)
        assert module.__spec__.name == f"osteodrill.{new}", (name, module.__spec__)  # its own spec, not the old name's
        assert [str(w.message) for w in warned] == [f"osteodrill.{name} moved to osteodrill.{new}; import it from there"], (name, how, warned)
        assert warned[0].filename in (__file__, "<string>"), (name, how, warned[0].filename)  # the caller's line, not importlib's
        for again in ("import", "from", "attribute"):
            assert imported(name, again) == (target, []), (name, again)  # once per name and process
    print("ok", len(osteodrill.MOVED))
""")


def test_an_old_flat_name_is_the_moved_module_and_warns_once_where_it_lives_now(tmp_path):
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("ray.rllib")
    script = tmp_path / "old_names.py"
    script.write_text(OLD_NAMES)
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.split() == ["ok", str(len(osteodrill.MOVED))], r.stdout + r.stderr


def test_python_shows_the_warning_for_a_script_that_imports_an_old_name():
    # No -W flag: Python's default filters show a DeprecationWarning only when it is blamed on
    # __main__, which is where the import statement is.
    r = subprocess.run(
        [sys.executable, "-c", "import osteodrill.server\nfrom osteodrill import server"], capture_output=True, text=True, timeout=120
    )
    lines = [line for line in r.stderr.splitlines() if "DeprecationWarning" in line]
    assert r.returncode == 0 and len(lines) == 1, r.stderr
    assert "<string>:1: DeprecationWarning: osteodrill.server moved to osteodrill.core.server; import it from there" in lines[0]


def test_importing_every_module_of_the_package_warns_of_no_old_name():
    code = textwrap.dedent("""
        import importlib, pkgutil, warnings
        warnings.filterwarnings("error", message=r"osteodrill\\.\\w+ moved to", category=DeprecationWarning)
        import osteodrill
        names = [m.name for m in pkgutil.walk_packages(osteodrill.__path__, "osteodrill.")]
        for name in names:
            importlib.import_module(name)
        print(len(names))
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and int(r.stdout.split()[-1]) > 30, r.stdout + r.stderr


ROOT = pathlib.Path(__file__).resolve().parent.parent
#: The code that must use the layered paths: the package, its tests, examples and benchmarks.
CODE = ["python-client/osteodrill", "python-client/tests", "python-client/benchmarks", "tests", "examples", "scripts"]


def _old_names_used(path: pathlib.Path, source: str):
    """Where ``source`` reaches a flat name: imports (relative ones resolved), dotted
    attributes (``osteodrill.server.X``) and strings (``importorskip("osteodrill.rllib")``)."""
    old = {f"osteodrill.{name}" for name in osteodrill.MOVED}
    package = None
    if path.is_relative_to(ROOT / "python-client"):
        relative = path.relative_to(ROOT / "python-client").with_suffix("")
        package = ".".join(relative.parts[:-1]) if relative.parts[0] == "osteodrill" else None
    for node in ast.walk(ast.parse(source)):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = (package or "").split(".")
                parts = parts[: len(parts) - node.level + 1]
                base = ".".join(parts + ([node.module] if node.module else []))
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "osteodrill":
            names = [f"osteodrill.{node.attr}"]
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value.startswith("osteodrill."):
            names = [node.value]
        for name in names:
            if any(name == o or name.startswith(o + ".") for o in old):
                yield f"{path.relative_to(ROOT)}:{node.lineno}: {name}"


def test_the_code_uses_no_old_flat_name():
    used = []
    for top in CODE:
        for path in sorted((ROOT / top).rglob("*.py")):
            if path in (ROOT / "python-client/osteodrill/__init__.py", pathlib.Path(__file__).resolve()) or "/v1/" in str(path):
                continue
            used += _old_names_used(path, path.read_text())
    assert used == [], "\n".join(used)


def test_the_scan_sees_each_way_of_naming_an_old_module():
    path = ROOT / "python-client/osteodrill/train/report.py"
    source = "import osteodrill.sb3\nfrom osteodrill import baselines\nfrom .. import training\nx = osteodrill.server.X\ny = 'osteodrill.rllib'\n"
    assert sorted(u.rsplit(": ", 1)[1] for u in _old_names_used(path, source)) == [
        "osteodrill.baselines",
        "osteodrill.rllib",
        "osteodrill.sb3",
        "osteodrill.server",
        "osteodrill.training",
    ]
    ok = "import osteodrill.envs.sb3\nfrom osteodrill.eval import baselines\nfrom . import sb3\nx = osteodrill.core.server.X\n"
    assert list(_old_names_used(path, ok)) == []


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
    assert r.returncode == 0 and "4 kept, 0 broken" in r.stdout, r.stdout + r.stderr
