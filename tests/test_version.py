"""One version number: the Python package's (pyproject.toml), the Cargo workspace's, and the
one the server binary reports; the changelog's latest release is that version and names the
current task versions; the Pythons the package says it supports are one consistent range."""

import pathlib
import re

import osteodrill
import tomllib

ROOT = pathlib.Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "python-client" / "pyproject.toml").read_text())["project"]


def test_package_cargo_and_server_report_one_version(client):
    cargo = tomllib.loads((ROOT / "Cargo.toml").read_text())["workspace"]["package"]["version"]
    assert PYPROJECT["version"] == cargo == osteodrill.__version__
    assert client.server_info().server_version == osteodrill.__version__


def test_changelog_latest_release_is_this_version_and_names_the_task_versions():
    text = (ROOT / "CHANGELOG.md").read_text()
    headings = re.findall(r"^## \[([^\]]+)\](?: - (\d{4}-\d{2}-\d{2}))?$", text, re.M)
    assert headings[0] == ("Unreleased", ""), "Keep a Changelog: [Unreleased] comes first"
    released = [(v, d) for v, d in headings[1:]]
    assert all(d for _, d in released), "every release has its date"
    assert released[0][0] == osteodrill.__version__, f"the latest release is {released[0][0]}, the package {osteodrill.__version__}"
    assert [d for _, d in released] == sorted((d for _, d in released), reverse=True), "newest first"
    latest = text.split(f"## [{released[0][0]}]")[1].split("\n## [")[0]
    for task, version in osteodrill.TASK_VERSIONS.items():
        assert f"{task}-v{version}" in latest, f"the latest release does not say the task became {task}-v{version}"


def test_supported_pythons_are_one_range_from_requires_python():
    floor = re.fullmatch(r">=3\.(\d+)", PYPROJECT["requires-python"]).group(1)
    minors = [int(c.rsplit(".", 1)[1]) for c in PYPROJECT["classifiers"] if re.fullmatch(r"Programming Language :: Python :: 3\.\d+", c)]
    assert minors == list(range(int(floor), int(floor) + len(minors))) and len(minors) >= 2, minors
