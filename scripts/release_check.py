"""The release artefacts of scripts/wheel.sh, checked as users get them.

    bash scripts/wheel.sh && .venv-release/bin/python scripts/release_check.py

1. **Tags.** Each wheel's platform tag is the one auditwheel finds the binary consistent with
   (its glibc symbol versions and its shared libraries), and its ELF is for the wheel's
   architecture.
2. **aarch64, run.** The aarch64 server under qemu-user (Debian's ``qemu-user`` and
   ``libc6-arm64-cross``): ``--version``, a short in-process ``bench``, and one gRPC
   reset and 200 steps from the x86_64 Python client, bit for bit the x86_64 server's.
3. **A real index.** A pypiserver on 127.0.0.1 (stopped when this ends) that falls back to the
   machine's normal index for what it does not hold; the wheels and the sdist are uploaded
   with twine. For every Python the package supports and this machine has, a fresh venv
   outside the checkout runs ``pip install --index-url http://127.0.0.1:PORT/simple
   osteodrill``, then ``tests/wheel_smoke.py`` with cargo off PATH, then the ``plot`` extra,
   whose dependencies come from the normal index. pip on an aarch64 machine would take the
   aarch64 wheel from the index (``pip download --platform``).
4. **The sdist.** Without cargo, ``pip install osteodrill-X.tar.gz`` fails with the one line
   saying so; with cargo it builds the server and installs it where the wheel has it.

Prints a line per check and a table of the artefacts at the end; exits non-zero at the first
failure, with the command's output.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
import zipfile

import tomllib

ROOT = pathlib.Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "python-client" / "pyproject.toml").read_text())
VERSION = PYPROJECT["project"]["version"]
DIST = ROOT / "dist"
SMOKE = ROOT / "tests" / "wheel_smoke.py"
NO_CARGO = "osteodrill: building the server from this source distribution needs Rust's cargo on PATH"
# ELF e_machine of each architecture (the ELF specification's numbers).
E_MACHINE = {"x86_64": 62, "aarch64": 183}
QEMU = ("qemu-aarch64", "/usr/aarch64-linux-gnu")  # Debian's qemu-user and libc6-arm64-cross
#: The release tools beside this interpreter (.venv-release/bin), whatever PATH says.
TOOLS = pathlib.Path(sys.executable).parent


class CheckFailed(Exception):
    pass


def say(text: str) -> None:
    print(f"release_check: {text}", flush=True)


def run(cmd, *, timeout=1800, ok=True, **kw) -> subprocess.CompletedProcess:
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout, **kw)
    if ok and r.returncode != 0:
        raise CheckFailed(f"{' '.join(map(str, cmd))} exited with {r.returncode}:\n{r.stdout}\n{r.stderr}")
    return r


def without_cargo() -> dict:
    """The environment with cargo and rustup off PATH and no OSTEODRILL_SERVER: a user's."""
    env = {k: v for k, v in os.environ.items() if k not in ("OSTEODRILL_SERVER", "CARGO_TARGET_DIR", "VIRTUAL_ENV")}
    env["PATH"] = ":".join(p for p in env["PATH"].split(":") if "cargo" not in p and "rustup" not in p and ".venv" not in p)
    return env


def supported_pythons() -> list[str]:
    """The minor versions pyproject's classifiers name (requires-python agrees: a test of its own)."""
    prefix = "Programming Language :: Python :: "
    return [c[len(prefix) :] for c in PYPROJECT["project"]["classifiers"] if re.fullmatch(r"3\.\d+", c[len(prefix) :])]


def find_python(minor: str) -> pathlib.Path | None:
    pyenv = pathlib.Path(os.environ.get("PYENV_ROOT", pathlib.Path.home() / ".pyenv")) / "versions"
    for candidate in sorted(pyenv.glob(f"{minor}.*/bin/python{minor}"), reverse=True):
        return candidate
    found = shutil.which(f"python{minor}")
    return pathlib.Path(found) if found else None


def artefacts() -> tuple[dict[str, pathlib.Path], pathlib.Path]:
    wheels = {}
    for arch in E_MACHINE:
        name = f"osteodrill-{VERSION}-py3-none-manylinux_2_17_{arch}.manylinux2014_{arch}.whl"
        if not (DIST / name).exists():
            raise CheckFailed(f"dist/{name} is missing: run bash scripts/wheel.sh")
        wheels[arch] = DIST / name
    sdist = DIST / f"osteodrill-{VERSION}.tar.gz"
    if not sdist.exists():
        raise CheckFailed(f"dist/{sdist.name} is missing: run bash scripts/wheel.sh")
    return wheels, sdist


def check_tags(arch: str, wheel: pathlib.Path, work: pathlib.Path) -> dict:
    platforms = wheel.name[: -len(".whl")].split("-")[-1].split(".")
    out = run([TOOLS / "auditwheel", "show", wheel]).stdout
    found = re.search(r'is consistent with the following platform tag:\s*"([^"]+)"', out)
    if not found or found.group(1) != platforms[0]:
        raise CheckFailed(f"{wheel.name}: tagged {platforms[0]}, auditwheel says:\n{out}")
    if "external shared libraries are required" in out:
        raise CheckFailed(f"{wheel.name}: the binary needs libraries outside the manylinux policy:\n{out}")
    binary = work / f"osteodrill-server-{arch}"
    with zipfile.ZipFile(wheel) as z:
        binary.write_bytes(z.read("osteodrill/bin/osteodrill-server"))
        info = z.getinfo("osteodrill/bin/osteodrill-server")
    binary.chmod(0o755)
    head = binary.read_bytes()[:20]
    machine = int.from_bytes(head[18:20], "little")
    if head[:4] != b"\x7fELF" or machine != E_MACHINE[arch]:
        raise CheckFailed(f"{wheel.name}: the binary's ELF machine is {machine}, not {arch}'s {E_MACHINE[arch]}")
    if (info.external_attr >> 16) & 0o111 == 0:
        raise CheckFailed(f"{wheel.name}: the binary is not executable in the wheel")
    glibc = max(re.findall(r"GLIBC_(\d+\.\d+)", out), key=lambda v: tuple(map(int, v.split("."))))
    say(f"{wheel.name}: auditwheel agrees ({found.group(1)}), ELF {arch}, newest glibc symbol {glibc}")
    return {"binary": binary, "glibc": glibc, "tag": ".".join(platforms)}


def check_a_false_tag_is_refused(wheel: pathlib.Path, work: pathlib.Path) -> None:
    """The tag check can fail: the same wheel with the server cargo builds natively here (linked
    against this machine's newer glibc) still claims manylinux_2_17, and must be refused."""
    native = ROOT / "target" / "release" / "osteodrill-server"
    if not native.exists():
        say("no target/release/osteodrill-server: the false-tag self-check is skipped")
        return
    fake = work / "false-tag" / wheel.name
    fake.parent.mkdir()
    with zipfile.ZipFile(wheel) as src, zipfile.ZipFile(fake, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            binary = item.filename == "osteodrill/bin/osteodrill-server"
            dst.writestr(item, native.read_bytes() if binary else src.read(item))
    try:
        check_tags("x86_64", fake, fake.parent)
    except CheckFailed as e:
        if "auditwheel says" not in str(e):
            raise
        say(f"a wheel of the natively linked server under the same tag is refused ({str(e).split(':')[0]})")
        return
    raise CheckFailed("a natively linked server passed as manylinux_2_17: the tag check proves nothing")


def qemu_wrapper(binary: pathlib.Path, work: pathlib.Path) -> pathlib.Path:
    qemu, sysroot = QEMU
    if shutil.which(qemu) is None or not pathlib.Path(sysroot, "lib", "ld-linux-aarch64.so.1").exists():
        raise CheckFailed(f"{qemu} or the aarch64 C library is missing: apt-get install qemu-user libc6-arm64-cross")
    wrapper = work / "osteodrill-server-aarch64-qemu"
    wrapper.write_text(f'#!/bin/sh\nexec {qemu} -L {sysroot} {binary} "$@"\n')
    wrapper.chmod(0o755)
    return wrapper


def check_aarch64_runs(wrapper: pathlib.Path, python: pathlib.Path, work: pathlib.Path) -> str:
    version = run([wrapper, "--version"]).stdout.strip()
    if version != f"osteodrill-server {VERSION}":
        raise CheckFailed(f"the aarch64 server says {version!r}")
    bench = run([wrapper, "bench", "--task", "FeedControl", "--envs", "16", "--seconds", "1", "--threads", "1"]).stdout
    rate = re.search(r'"env_steps_per_s":\s*([0-9.e+]+)', bench)
    if not rate or float(rate.group(1)) <= 0:
        raise CheckFailed(f"the aarch64 bench printed {bench!r}")
    env = {**without_cargo(), "OSTEODRILL_SERVER": str(wrapper)}
    # 200 steps (2 s of drilling, through contact into the bone) of a seeded FeedControl episode; the
    # digest of every observation and reward, compared with the x86_64 server's.
    script = (
        "import hashlib, gymnasium, numpy as np, osteodrill\n"
        "env = gymnasium.make('osteodrill/FeedControl-v3')\n"
        "obs, _ = env.reset(seed=7)\n"
        "digest = hashlib.sha256(obs.tobytes())\n"
        "for _ in range(200):\n"
        "    obs, reward, terminated, truncated, _ = env.step(np.array([0.5, 0.8], np.float32))\n"
        "    digest.update(obs.tobytes() + np.float64(reward).tobytes())\n"
        "    if terminated or truncated: break\n"
        "info = env.unwrapped._backend.client.server_info()\n"
        "assert info.server_version == osteodrill.__version__, info\n"
        "print(digest.hexdigest()[:16], obs[:3])\n"
    )
    emulated = run([python, "-c", script], env=env, cwd=work, timeout=900).stdout.strip()
    native = run([python, "-c", script], env=without_cargo(), cwd=work, timeout=600).stdout.strip()
    same = emulated.split()[0] == native.split()[0]
    say(
        f"aarch64 under qemu: --version ok, bench {float(rate.group(1)):.0f} env-steps/s emulated, "
        f"gRPC reset + 200 steps: {emulated} (x86_64: {native})"
    )
    # Rust does not fuse multiplies and adds on its own and both use glibc's libm of one
    # version here, so the two ISAs agree bit for bit; a difference is a portability bug.
    if not same:
        raise CheckFailed(f"the aarch64 server's trajectory {emulated} differs from x86_64's {native}")
    return f"--version, bench ({float(rate.group(1)):.0f} env-steps/s emulated), gRPC reset and 200 steps bit-identical to x86_64's"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def local_index(work: pathlib.Path):
    """A pypiserver on 127.0.0.1 holding the artefacts; stopped on the way out, whatever happens."""
    packages = work / "packages"
    packages.mkdir()
    port = free_port()
    normal = os.environ.get("PIP_INDEX_URL", "https://pypi.org/simple/")
    log = open(work / "pypiserver.log", "w")
    proc = subprocess.Popen(
        [
            str(TOOLS / "pypi-server"),
            "run",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--authenticate",
            ".",
            "--passwords",
            ".",
            "--fallback-url",
            normal,
            str(packages),
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        for _ in range(200):
            with contextlib.suppress(OSError):
                urllib.request.urlopen(f"{url}/simple/", timeout=1).close()
                break
            if proc.poll() is not None:
                raise CheckFailed(f"pypiserver exited:\n{(work / 'pypiserver.log').read_text()}")
            time.sleep(0.1)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


def upload(url: str, files: list[pathlib.Path]) -> None:
    run([TOOLS / "twine", "check", "--strict", *files])
    run([TOOLS / "twine", "upload", "--non-interactive", "--repository-url", f"{url}/", "-u", "osteodrill", "-p", "x", *files])
    listing = urllib.request.urlopen(f"{url}/simple/osteodrill/", timeout=10).read().decode()
    for f in files:
        if f.name not in listing:
            raise CheckFailed(f"the index does not list {f.name} after the upload:\n{listing}")
    say(f"twine check and upload of {len(files)} files to {url}: listed")


def venv(python: pathlib.Path, where: pathlib.Path) -> pathlib.Path:
    run([python, "-m", "venv", where])
    return where / "bin" / "python"


def pip_install(py: pathlib.Path, *args, **kw) -> subprocess.CompletedProcess:
    r = run([py, "-m", "pip", "install", "--no-cache-dir", *args], env=without_cargo(), **kw)
    noise = [line for line in (r.stdout + r.stderr).splitlines() if re.search(r"warning|deprecat", line, re.I)]
    if noise:
        raise CheckFailed(f"pip install {' '.join(args)} printed warnings:\n" + "\n".join(noise))
    return r


def check_python(minor: str, python: pathlib.Path, url: str, work: pathlib.Path) -> tuple[pathlib.Path, float]:
    home = work / f"py{minor}"
    home.mkdir()
    py = venv(python, home / "venv")
    started = time.monotonic()
    r = pip_install(py, "--index-url", f"{url}/simple", "osteodrill", cwd=home)
    wheel = re.search(r"osteodrill-[^ ]*\.whl", r.stdout)
    if not wheel or "manylinux_2_17_x86_64" not in wheel.group(0):
        raise CheckFailed(f"Python {minor}: pip did not take the manylinux wheel from the index:\n{r.stdout}")
    seconds = time.monotonic() - started
    run([py, SMOKE], env=without_cargo(), cwd=home, timeout=900)
    versions = run([py, "-m", "osteodrill", "--version"], env=without_cargo(), cwd=home).stdout.splitlines()
    if versions[0] != f"osteodrill {VERSION}" or not versions[1].startswith(f"osteodrill-server {VERSION} ("):
        raise CheckFailed(f"Python {minor}: --version printed {versions}")
    # An extra: osteodrill from the local index, matplotlib and its dependencies from the normal
    # one (the index's fallback); then the figure the base install skipped is drawn.
    pip_install(py, "--index-url", f"{url}/simple", "osteodrill[plot]", cwd=home)
    run(
        [py, "-m", "osteodrill", "bench-detectors", "--episodes", "10", "--detectors", "none,kalman", "--out", "bench"],
        env=without_cargo(),
        cwd=home,
    )
    if not (home / "bench" / "overshoot.png").exists():
        raise CheckFailed(f"Python {minor}: osteodrill[plot] drew no overshoot.png")
    say(f"Python {minor}: pip install from the index ({seconds:.0f} s), wheel smoke test ok, --version, [plot] extra: ok")
    return py, seconds


def check_aarch64_from_index(url: str, work: pathlib.Path) -> None:
    # The x86_64 pip as an aarch64 machine's would choose: same index, aarch64's platform tags.
    into = work / "aarch64-download"
    run(
        [
            sys.executable,
            "-m",
            "pip",
            "download",
            "--no-cache-dir",
            "--no-deps",
            "--only-binary=:all:",
            "--platform",
            "manylinux2014_aarch64",
            "--python-version",
            "3.11",
            "--index-url",
            f"{url}/simple",
            "-d",
            into,
            "osteodrill",
        ]
    )
    got = [p.name for p in into.iterdir()]
    if got != [f"osteodrill-{VERSION}-py3-none-manylinux_2_17_aarch64.manylinux2014_aarch64.whl"]:
        raise CheckFailed(f"pip for aarch64 took {got} from the index")
    say("pip for an aarch64 machine takes the aarch64 wheel from the index")


def check_sdist(sdist: pathlib.Path, python: pathlib.Path, work: pathlib.Path) -> float:
    home = work / "sdist"
    home.mkdir()
    py = venv(python, home / "venv")
    r = run([py, "-m", "pip", "install", "--no-cache-dir", sdist], env=without_cargo(), cwd=home, ok=False)
    lines = [line for line in (r.stdout + r.stderr).splitlines() if NO_CARGO in line]
    if r.returncode == 0 or len(lines) != 1:
        raise CheckFailed(f"the sdist without cargo: exit {r.returncode}, {len(lines)} lines naming cargo:\n{r.stdout}\n{r.stderr}")
    say(f"sdist without cargo: refused with one line: {lines[0].strip()!r}")
    # With cargo: the user's environment, cargo on PATH. The build goes into the workspace's
    # target/, whose release profile is the sdist's: it reuses the dependencies the tests'
    # build compiled (its own crates are built again, from the sdist's sources).
    env = {k: v for k, v in os.environ.items() if k not in ("OSTEODRILL_SERVER", "VIRTUAL_ENV")}
    env["CARGO_TARGET_DIR"] = str(ROOT / "target")
    started = time.monotonic()
    run([py, "-m", "pip", "install", "--no-cache-dir", sdist], env=env, cwd=home, timeout=3600)
    seconds = time.monotonic() - started
    run([py, SMOKE], env=without_cargo(), cwd=home, timeout=900)
    say(f"sdist with cargo: built the server and installed it in the package ({seconds:.0f} s), wheel smoke test ok")
    return seconds


def main() -> int:
    wheels, sdist = artefacts()
    pythons = {m: find_python(m) for m in supported_pythons()}
    missing = [m for m, p in pythons.items() if p is None]
    if f"{sys.version_info.major}.{sys.version_info.minor}" not in pythons:
        raise CheckFailed(f"this Python ({sys.version.split()[0]}) is not among the supported {list(pythons)}")
    with tempfile.TemporaryDirectory(prefix="osteodrill-release-") as tmp:
        work = pathlib.Path(tmp)
        tags = {arch: check_tags(arch, w, work) for arch, w in wheels.items()}
        check_a_false_tag_is_refused(wheels["x86_64"], work)
        wrapper = qemu_wrapper(tags["aarch64"]["binary"], work)
        installed = {}
        with local_index(work) as url:
            upload(url, [*wheels.values(), sdist])
            for minor, python in pythons.items():
                if python is None:
                    say(f"Python {minor}: not on this machine, not tested")
                    continue
                installed[minor] = check_python(minor, python, url, work)
            check_aarch64_from_index(url, work)
        default = f"{sys.version_info.major}.{sys.version_info.minor}"
        aarch64 = check_aarch64_runs(wrapper, installed[default][0], work)
        sdist_s = check_sdist(sdist, pythons[default], work)
    print()
    print("| artefact | tag | size | glibc floor |")
    print("|---|---|---|---|")
    for arch, w in wheels.items():
        print(f"| `{w.name}` | `{tags[arch]['tag']}` | {w.stat().st_size / 1e6:.1f} MB | {tags[arch]['glibc']} |")
    print(f"| `{sdist.name}` | source (builds with cargo: {sdist_s:.0f} s here) | {sdist.stat().st_size / 1e6:.1f} MB | — |")
    print()
    print(
        f"Pythons installed from the local index: {', '.join(installed)}"
        + (f"; not on this machine: {', '.join(missing)}" if missing else "")
    )
    print(f"aarch64 under qemu-user: {aarch64}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except CheckFailed as e:
        print(f"release_check: FAILED: {e}", file=sys.stderr)
        sys.exit(1)
